"""Every message that crosses a process boundary, as pydantic models with numpy-array fields.

Models validate themselves on construction (shapes, dtypes, limits, finiteness) and raise
:class:`schemas.errors.WireError`; :mod:`schemas.wire` turns them into and out of msgpack. The models do
not serialise themselves: one stateless codec does, for every process.

Array fields are numpy arrays of the wire dtype (``k`` uint16, counts uint32, means float64, extremes
float32); models treat them as read-only.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    InstanceOf,
    Strict,
    ValidationInfo,
    model_validator,
)

from schemas import limits
from schemas.cellstats import CellStats
from schemas.errors import WireError
from schemas.limits import GiaSupport

_ID = re.compile(limits.ID_PATTERN)


_INT_MIN = -(2**63)
_INT_MAX = 2**64 - 1
"""msgpack's integer range: anything outside could not be encoded."""


def _wire_int(value: Any) -> int:
    """An integer without coercion: ``int`` or numpy integer, never bool, str or float.

    Lax pydantic would read ``"3"``, ``3.0`` or ``True`` as 3; on the wire that is a type error.
    Raises ValueError (pydantic reports it as a ValidationError of the field).
    """
    if type(value) is int:
        number = value
    elif isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ValueError(f"an integer is required, got {type(value).__name__}")
    else:
        number = int(value)
    if not _INT_MIN <= number <= _INT_MAX:
        raise ValueError(f"{number} is outside the msgpack integer range")
    return number


WireInt = Annotated[int, BeforeValidator(_wire_int)]
"""int or numpy integer; bool, str and float are rejected."""
WireFloat = Annotated[float, Strict()]
"""float, numpy float or int; bool and str are rejected (strict pydantic float)."""
WireStr = Annotated[str, Strict()]
"""str only; bytes are rejected."""

_PREVALIDATED = object()
"""Context marker of :func:`prevalidated_context`: the codec has already checked the layer arrays."""


def prevalidated_context() -> dict[str, object]:
    """Validation context under which StatsLayer/SlipLayer skip their array checks.

    Only :mod:`schemas.wire.layers` uses it, after checking all layers of a tile in a few batched numpy
    calls (the per-layer checks cost several µs a layer, the fusion server's budget is ~20 µs a delta).
    Tile messages hold their layers as ``InstanceOf`` fields, so pydantic does not re-run a layer's
    validator when the tile is validated.
    """
    return {"schemas.prevalidated": _PREVALIDATED}


def _is_prevalidated(info: ValidationInfo) -> bool:
    ctx = info.context
    return isinstance(ctx, dict) and ctx.get("schemas.prevalidated") is _PREVALIDATED


class _Model(BaseModel):
    model_config = ConfigDict(arbitrary_types_allowed=True, extra="forbid", frozen=True)


# ---- validation helpers ---------------------------------------------------------------------------

def check_id(value: str, field: str) -> None:
    """Mission/agent id pattern (``fullmatch``: ``$`` alone would accept a trailing newline)."""
    if not isinstance(value, str) or not _ID.fullmatch(value):
        raise WireError("invalid", f"{value!r} must match {limits.ID_PATTERN}", field)


def check_array(
    value: Any, field: str, dtype: str, shape: tuple[int | None, ...], finite: bool = True
) -> np.ndarray:
    """Check an array's dtype and shape (``None`` = any length); return it."""
    if not isinstance(value, np.ndarray):
        raise WireError("invalid", f"expected a numpy array, got {type(value).__name__}", field)
    want_dtype = _DTYPES.get(dtype) or np.dtype(dtype)
    if value.dtype != want_dtype:
        raise WireError("invalid", f"dtype {value.dtype} where {want_dtype} is required", field)
    if value.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, value.shape, strict=True)
    ):
        want = "×".join("N" if s is None else str(s) for s in shape)
        raise WireError("invalid", f"shape {value.shape} where {want} is required", field)
    if finite and value.dtype.kind == "f" and value.size and not np.isfinite(value).all():
        raise WireError("non_finite", "NaN or inf values", field)
    return value


_DTYPES = {name: np.dtype(name) for name in ("<u2", "<u4", "<f8", "<f4", "u1")}


def check_finite(value: float, field: str) -> None:
    if not math.isfinite(value):
        raise WireError("non_finite", f"{value} is not finite", field)


def _check_k(k: np.ndarray, field: str) -> None:
    if k.shape[0] > limits.MAX_CELLS_PER_LAYER:
        raise WireError("limit", f"{k.shape[0]} cells > {limits.MAX_CELLS_PER_LAYER}", field)
    if k.shape[0] == 0:
        raise WireError("invalid", "a layer must touch at least one cell", field)
    if k.shape[0] > 1 and not bool((k[1:] > k[:-1]).all()):
        raise WireError("invalid", "k must be strictly increasing (no repeats)", field)
    if int(k[-1]) >= limits.MAX_CELLS_PER_LAYER:
        raise WireError("limit", f"index {int(k[-1])} >= {limits.MAX_CELLS_PER_LAYER}", field)


def _check_tile_coords(tx: int, ty: int, field: str) -> None:
    if abs(tx) > limits.MAX_TILE_COORD or abs(ty) > limits.MAX_TILE_COORD:
        raise WireError("limit", f"tile {(tx, ty)} beyond ±{limits.MAX_TILE_COORD}", field)


def _check_digest(digest: list[tuple[int, int, int]], field: str) -> None:
    for tx, ty, seq in digest:
        _check_tile_coords(tx, ty, field)
        if seq < 1:
            raise WireError("invalid", f"digest entry {(tx, ty, seq)}: seq starts at 1", field)


def _check_sparse_layer(layer: StatsLayer | SlipLayer, dtypes: dict[str, str]) -> None:
    """Dtypes, equal lengths and the ``k`` rules of one sparse layer (StatsLayer or SlipLayer)."""
    for name, dtype in dtypes.items():
        check_array(getattr(layer, name), name, dtype, (None,))
    k = layer.k
    for name in dtypes:
        if getattr(layer, name).shape[0] != k.shape[0]:
            raise WireError("invalid", f"length {getattr(layer, name).shape[0]} != len(k) {k.shape[0]}", name)
    _check_k(k, "k")


# ---- tile payloads --------------------------------------------------------------------------------

class StatsLayer(_Model):
    """Touched cells of one CellStats layer of a tile: in-tile index ``k`` and the statistics."""

    k: np.ndarray
    n: np.ndarray
    mean: np.ndarray
    m2: np.ndarray
    min: np.ndarray
    max: np.ndarray

    DTYPES: ClassVar[dict[str, str]] = {
        "k": "<u2", "n": "<u4", "mean": "<f8", "m2": "<f8", "min": "<f4", "max": "<f4",
    }

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> StatsLayer:
        if _is_prevalidated(info):
            return self
        _check_sparse_layer(self, self.DTYPES)
        if not bool((self.n >= 1).all()):
            raise WireError("invalid", "n must be >= 1", "n")
        return self

    @classmethod
    def from_cellstats(cls, k: np.ndarray, stats: CellStats) -> StatsLayer:
        """Wire form of ``stats`` (one entry per ``k``)."""
        return cls(
            k=np.asarray(k, dtype="<u2"),
            n=np.asarray(stats.n, dtype="<u4"),
            mean=np.asarray(stats.mean, dtype="<f8"),
            m2=np.asarray(stats.m2, dtype="<f8"),
            min=np.asarray(stats.min, dtype="<f4"),
            max=np.asarray(stats.max, dtype="<f4"),
        )

    def cellstats(self) -> CellStats:
        """As a CellStats over the touched cells (int64 counts, float64 values)."""
        return CellStats(
            n=self.n.astype(np.int64),
            mean=self.mean.astype(np.float64),
            m2=self.m2.astype(np.float64),
            min=self.min.astype(np.float64),
            max=self.max.astype(np.float64),
        )


class SlipLayer(_Model):
    """Touched cells of the slip layer: footholds (touchdowns) and slip events (onsets)."""

    k: np.ndarray
    footholds: np.ndarray
    events: np.ndarray

    DTYPES: ClassVar[dict[str, str]] = {"k": "<u2", "footholds": "<u4", "events": "<u4"}

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> SlipLayer:
        if _is_prevalidated(info):
            return self
        _check_sparse_layer(self, self.DTYPES)
        return self


class TileMessage(_Model):
    """Fields shared by TileDelta and TileState (docs/design.md's wire format): the type to accept
    when either will do (merging into a tile, a mission's contributions)."""

    mission: WireStr
    agent: WireStr
    epoch: WireInt = Field(ge=0)
    tile: tuple[WireInt, WireInt]
    res: WireFloat
    T: WireInt = 32
    seq: WireInt = Field(ge=0)
    t: WireFloat
    gia_support: GiaSupport = "stride"
    layers: dict[WireStr, InstanceOf[StatsLayer]] = Field(default_factory=dict)
    """Touched cells per CellStats layer (layers without touched cells omitted)."""
    slip: InstanceOf[SlipLayer] | None = None
    """Touched cells of the slip layer; on the wire it travels inside ``"layers"`` as ``"slip"``."""

    @model_validator(mode="after")
    def _check(self) -> TileMessage:
        check_id(self.mission, "mission")
        if self.agent != "fused":
            check_id(self.agent, "agent")
        _check_tile_coords(*self.tile, "tile")
        if self.T != 32:
            raise WireError("invalid", f"T = {self.T}, only 32 is supported", "T")
        check_finite(self.res, "res")
        if self.res <= 0:
            raise WireError("invalid", "res must be > 0", "res")
        check_finite(self.t, "t")
        for name in self.layers:
            if name not in limits.STATS_LAYERS:
                raise WireError("invalid", f"unknown layer {name!r} (known: {limits.LAYERS})", "layers")
        return self

    def cell_count(self) -> int:
        """Touched cells summed over layers."""
        return sum(int(layer.k.shape[0]) for layer in self.layers.values()) + (
            int(self.slip.k.shape[0]) if self.slip is not None else 0
        )


class TileDelta(TileMessage):
    """The cells of one tile touched since the agent's previous delta of that tile."""

    KIND: ClassVar[str] = "tile_delta"

    @model_validator(mode="after")
    def _check_seq(self) -> TileDelta:
        if self.seq < 1:
            raise WireError("invalid", "seq starts at 1", "seq")
        return self


class TileState(TileMessage):
    """The cumulative statistics of one tile: the merge of exactly deltas 1..seq of its epoch."""

    KIND: ClassVar[str] = "tile_state"


# ---- agent status ---------------------------------------------------------------------------------

class Pose(_Model):
    p: tuple[WireFloat, WireFloat, WireFloat]
    """Position (m), mission frame."""
    q: tuple[WireFloat, WireFloat, WireFloat, WireFloat]
    """Quaternion (x, y, z, w), mission frame."""


class Twist(_Model):
    v: tuple[WireFloat, WireFloat, WireFloat]
    """Linear velocity (m/s), mission frame."""
    w: tuple[WireFloat, WireFloat, WireFloat]
    """Angular velocity (rad/s)."""


TaskState = Literal["idle", "en_route", "reached", "abandoned"]
"""A scout's account of its task: none, walking to it, arrived, given up (no progress)."""

TaskReason = Literal["frontier", "operator", "covered", "no_target", "unknown_agent"]
"""Why a task message holds its target: the planner's frontier, an operator override, or why not."""


class AgentStatus(_Model):
    KIND: ClassVar[str] = "agent_status"

    mission: WireStr
    agent: WireStr
    epoch: WireInt = Field(ge=0)
    t: WireFloat
    robot: WireStr
    pose: Pose
    twist: Twist
    digest: list[tuple[WireInt, WireInt, WireInt]] = Field(default_factory=list)
    held: list[tuple[WireInt, list[tuple[WireInt, WireInt, WireInt]]]] = Field(default_factory=list)
    counters: dict[WireStr, WireInt] = Field(default_factory=dict)
    # ---- exploration (optional: absent on the wire when None; docs/design.md "Team exploration") ----
    task_target: tuple[WireFloat, WireFloat] | None = None
    """The target (x, y, m) the scout is walking to, None when it has none."""
    task_state: TaskState | None = None
    """How the scout's current task stands, by its own account (the server infers arrival and
    abandonment from it and from progress over time; asking for a task has no side effect)."""
    fallen: bool | None = None
    """True once the scout has fallen (its own estimate of tilt and base height)."""

    @model_validator(mode="after")
    def _check(self) -> AgentStatus:
        check_id(self.mission, "mission")
        check_id(self.agent, "agent")
        check_finite(self.t, "t")
        if self.task_target is not None and not all(np.isfinite(self.task_target)):
            raise WireError("non_finite", "NaN or inf values", "task_target")
        for name, vec in (("pose.p", self.pose.p), ("pose.q", self.pose.q), ("twist.v", self.twist.v),
                          ("twist.w", self.twist.w)):
            if not all(np.isfinite(vec)):
                raise WireError("non_finite", "NaN or inf values", name)
        _check_digest(self.digest, "digest")
        for i, (epoch, digest) in enumerate(self.held):
            if epoch < 0:
                raise WireError("invalid", f"epoch {epoch} < 0", f"held.{i}")
            _check_digest(digest, f"held.{i}")
        return self



# ---- proprioception -------------------------------------------------------------------------------

class ProprioFrames(_Model):
    """A batch of N proprioceptive frames: the agent's only input (and the log-file record)."""

    KIND: ClassVar[str] = "proprio_frames"
    ARRAYS: ClassVar[dict[str, tuple[str, tuple[int, ...]]]] = {
        "t": ("<f8", ()),
        "q": ("<f8", (limits.N_JOINTS,)),
        "qd": ("<f8", (limits.N_JOINTS,)),
        "tau": ("<f8", (limits.N_JOINTS,)),
        "imu_acc": ("<f8", (3,)),
        "imu_gyro": ("<f8", (3,)),
        "base_p": ("<f8", (3,)),
        "base_q": ("<f8", (4,)),
        "base_v": ("<f8", (3,)),
        "base_w": ("<f8", (3,)),
        "contact": ("u1", (4,)),
    }
    OPTIONAL_ARRAYS: ClassVar[dict[str, tuple[str, tuple[int, ...]]]] = {
        "foot_p_des": ("<f8", (4, 3)),
        "foot_v_des": ("<f8", (4, 3)),
    }

    mission: WireStr
    agent: WireStr
    robot: WireStr
    n: WireInt = Field(ge=1)
    joints: list[WireStr]
    feet: list[WireStr] = Field(default_factory=lambda: list(limits.FEET))
    gravity: WireFloat
    gait_period: WireFloat | None = None
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    imu_acc: np.ndarray
    imu_gyro: np.ndarray
    base_p: np.ndarray
    base_q: np.ndarray
    base_v: np.ndarray
    base_w: np.ndarray
    contact: np.ndarray
    foot_p_des: np.ndarray | None = None
    foot_v_des: np.ndarray | None = None

    @model_validator(mode="after")
    def _check(self) -> ProprioFrames:
        check_id(self.mission, "mission")
        check_id(self.agent, "agent")
        if len(self.joints) != limits.N_JOINTS:
            raise WireError(
                "invalid", f"{len(self.joints)} joint names, {limits.N_JOINTS} required", "joints"
            )
        if len(self.feet) != len(limits.FEET):
            raise WireError("invalid", f"{len(self.feet)} feet, 4 required", "feet")
        check_finite(self.gravity, "gravity")
        if self.gait_period is not None:
            check_finite(self.gait_period, "gait_period")
        for name, (dtype, tail) in self.ARRAYS.items():
            check_array(getattr(self, name), name, dtype, (self.n, *tail))
        for name, (dtype, tail) in self.OPTIONAL_ARRAYS.items():
            value = getattr(self, name)
            if value is not None:
                check_array(value, name, dtype, (self.n, *tail), finite=False)
                if np.isinf(value).any():
                    raise WireError("non_finite", "inf values (NaN alone means undefined)", name)
        if self.n > 1 and not bool((self.t[1:] >= self.t[:-1]).all()):  # no subtraction: no overflow at ±1e308
            raise WireError("invalid", "t must not decrease", "t")
        return self


# ---- fusion-server messages -----------------------------------------------------------------------

class AppliedList(_Model):
    """What the fusion server holds of one agent: ``[[epoch, tx, ty, seq], ...]``."""

    KIND: ClassVar[str] = "applied"
    applied: list[tuple[WireInt, WireInt, WireInt, WireInt]] = Field(default_factory=list)

    @model_validator(mode="after")
    def _check(self) -> AppliedList:
        for epoch, tx, ty, seq in self.applied:
            _check_tile_coords(tx, ty, "applied")
            if epoch < 0 or seq < 0:
                entry = (epoch, tx, ty, seq)
                raise WireError("invalid", f"entry {entry}: epoch and seq must be >= 0", "applied")
        return self


class FusedUpdates(_Model):
    """Notice after each merge batch: the map version and the tiles that changed."""

    KIND: ClassVar[str] = "fused_updates"
    version: WireInt = Field(ge=0)
    tiles: list[tuple[WireInt, WireInt]] = Field(default_factory=list)

    @model_validator(mode="after")
    def _check(self) -> FusedUpdates:
        for tx, ty in self.tiles:
            _check_tile_coords(tx, ty, "tiles")
        return self


class Task(_Model):
    """The fusion server's answer on ``fused/task/<agent>``: where the scout should go next.

    ``target`` is None when there is nothing to do (``reason`` says why: the field is covered, no
    reachable frontier, or the agent is unknown); ``path`` is the planned polyline from the scout's
    last reported position to the target on the fused cost map (empty without a target)."""

    KIND: ClassVar[str] = "task"
    mission: WireStr
    agent: WireStr
    target: tuple[WireFloat, WireFloat] | None = None
    path: list[tuple[WireFloat, WireFloat]] = Field(default_factory=list, max_length=limits.MAX_TASK_PATH_POINTS)
    reason: TaskReason

    @model_validator(mode="after")
    def _check(self) -> Task:
        check_id(self.mission, "mission")
        check_id(self.agent, "agent")
        if self.target is not None and not all(np.isfinite(self.target)):
            raise WireError("non_finite", "NaN or inf values", "target")
        for i, point in enumerate(self.path):
            if not all(np.isfinite(point)):
                raise WireError("non_finite", "NaN or inf values", f"path.{i}")
        if self.target is None and self.path:
            raise WireError("invalid", "a path without a target", "path")
        return self


Message = TileDelta | TileState | AgentStatus | ProprioFrames | AppliedList | FusedUpdates | Task
MESSAGE_TYPES: dict[str, type[_Model]] = {
    cls.KIND: cls for cls in (TileDelta, TileState, AgentStatus, ProprioFrames, AppliedList, FusedUpdates, Task)
}
