"""Every message that crosses a process boundary, as pydantic models with numpy-array fields.

Models validate themselves on construction (shapes, dtypes, limits, finiteness) and raise
:class:`schemas.errors.WireError`; :mod:`schemas.codec` turns them into and out of msgpack. The models do
not serialise themselves (one stateless codec, as the style notes ask).

Array fields are numpy arrays of the wire dtype (``k`` uint16, counts uint32, means float64, extremes
float32); models treat them as read-only.
"""

from __future__ import annotations

import re
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas import limits
from schemas.cellstats import CellStats
from schemas.errors import WireError

_ID = re.compile(limits.ID_PATTERN)


class _Model(BaseModel):
    model_config = ConfigDict(arbitrary_types_allowed=True, extra="forbid", frozen=True)


# ---- validation helpers ---------------------------------------------------------------------------

def check_id(value: str, field: str) -> None:
    if not _ID.match(value):
        raise WireError("invalid", f"{value!r} must match {limits.ID_PATTERN}", field)


def check_array(
    value: Any, field: str, dtype: str, shape: tuple[int | None, ...], finite: bool = True
) -> np.ndarray:
    """Check an array's dtype and shape (``None`` = any length); return it."""
    if not isinstance(value, np.ndarray):
        raise WireError("invalid", f"expected a numpy array, got {type(value).__name__}", field)
    if value.dtype != np.dtype(dtype):
        raise WireError("invalid", f"dtype {value.dtype} where {np.dtype(dtype)} is required", field)
    if value.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, value.shape)):
        want = "×".join("N" if s is None else str(s) for s in shape)
        raise WireError("invalid", f"shape {value.shape} where {want} is required", field)
    if finite and value.dtype.kind == "f" and value.size and not np.isfinite(value).all():
        raise WireError("non_finite", "NaN or inf values", field)
    return value


def check_finite(value: float, field: str) -> None:
    if not np.isfinite(value):
        raise WireError("non_finite", f"{value} is not finite", field)


def _check_k(k: np.ndarray, field: str) -> None:
    if k.shape[0] > limits.MAX_CELLS_PER_LAYER:
        raise WireError("limit", f"{k.shape[0]} cells > {limits.MAX_CELLS_PER_LAYER}", field)
    if k.shape[0] == 0:
        raise WireError("invalid", "a layer must touch at least one cell", field)
    if int(k[-1]) >= limits.MAX_CELLS_PER_LAYER:
        raise WireError("limit", f"index {int(k.max())} >= {limits.MAX_CELLS_PER_LAYER}", field)
    if k.shape[0] > 1 and not bool((k[1:] > k[:-1]).all()):
        raise WireError("invalid", "k must be strictly increasing", field)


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
    def _check(self) -> StatsLayer:
        for name, dtype in self.DTYPES.items():
            check_array(getattr(self, name), name, dtype, (None,))
        size = self.k.shape[0]
        for name in self.DTYPES:
            if getattr(self, name).shape[0] != size:
                raise WireError("invalid", f"length {getattr(self, name).shape[0]} != len(k) {size}", name)
        _check_k(self.k, "k")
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
    def _check(self) -> SlipLayer:
        for name, dtype in self.DTYPES.items():
            check_array(getattr(self, name), name, dtype, (None,))
        size = self.k.shape[0]
        for name in self.DTYPES:
            if getattr(self, name).shape[0] != size:
                raise WireError("invalid", f"length {getattr(self, name).shape[0]} != len(k) {size}", name)
        _check_k(self.k, "k")
        return self


class _TileBase(_Model):
    """Fields shared by TileDelta and TileState (DESIGN.md's wire format)."""

    mission: str
    agent: str
    epoch: int = Field(ge=0)
    tile: tuple[int, int]
    res: float
    T: int = 32
    seq: int = Field(ge=0)
    t: float
    gia_support: Literal["stride", "stance"] = "stride"
    layers: dict[str, StatsLayer] = Field(default_factory=dict)
    slip: SlipLayer | None = None

    @model_validator(mode="after")
    def _check(self) -> _TileBase:
        check_id(self.mission, "mission")
        if self.agent != "fused":
            check_id(self.agent, "agent")
        tx, ty = self.tile
        if abs(tx) > limits.MAX_TILE_COORD or abs(ty) > limits.MAX_TILE_COORD:
            raise WireError("limit", f"tile {self.tile} beyond ±{limits.MAX_TILE_COORD}", "tile")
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


class TileDelta(_TileBase):
    """The cells of one tile touched since the agent's previous delta of that tile."""

    KIND: ClassVar[str] = "tile_delta"

    @model_validator(mode="after")
    def _check_seq(self) -> TileDelta:
        if self.seq < 1:
            raise WireError("invalid", "seq starts at 1", "seq")
        return self


class TileState(_TileBase):
    """The cumulative statistics of one tile: the merge of exactly deltas 1..seq of its epoch."""

    KIND: ClassVar[str] = "tile_state"


# ---- agent status ---------------------------------------------------------------------------------

class Pose(_Model):
    p: tuple[float, float, float]
    q: tuple[float, float, float, float]
    """Quaternion (x, y, z, w), mission frame."""


class Twist(_Model):
    v: tuple[float, float, float]
    w: tuple[float, float, float]


class AgentStatus(_Model):
    KIND: ClassVar[str] = "agent_status"

    mission: str
    agent: str
    epoch: int = Field(ge=0)
    t: float
    robot: str
    pose: Pose
    twist: Twist
    digest: list[tuple[int, int, int]] = Field(default_factory=list)
    held: list[tuple[int, list[tuple[int, int, int]]]] = Field(default_factory=list)
    counters: dict[str, int] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _check(self) -> AgentStatus:
        check_id(self.mission, "mission")
        check_id(self.agent, "agent")
        check_finite(self.t, "t")
        for name, vec in (("pose.p", self.pose.p), ("pose.q", self.pose.q), ("twist.v", self.twist.v),
                          ("twist.w", self.twist.w)):
            if not all(np.isfinite(vec)):
                raise WireError("non_finite", "NaN or inf values", name)
        for tx, ty, seq in self.digest:
            if abs(tx) > limits.MAX_TILE_COORD or abs(ty) > limits.MAX_TILE_COORD or seq < 1:
                raise WireError("limit", f"digest entry {(tx, ty, seq)} out of range", "digest")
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

    mission: str
    agent: str
    robot: str
    n: int = Field(ge=1)
    joints: list[str]
    feet: list[str] = Field(default_factory=lambda: list(limits.FEET))
    gravity: float
    gait_period: float | None = None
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
            raise WireError("invalid", f"{len(self.joints)} joint names, {limits.N_JOINTS} required", "joints")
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
        if self.n > 1 and not bool((np.diff(self.t) >= 0).all()):
            raise WireError("invalid", "t must not decrease", "t")
        return self


# ---- fusion-server messages -----------------------------------------------------------------------

class AppliedList(_Model):
    """What the fusion server holds of one agent: ``[[epoch, tx, ty, seq], ...]``."""

    KIND: ClassVar[str] = "applied"
    applied: list[tuple[int, int, int, int]] = Field(default_factory=list)


class FusedUpdates(_Model):
    """Notice after each merge batch: the map version and the tiles that changed."""

    KIND: ClassVar[str] = "fused_updates"
    version: int = Field(ge=0)
    tiles: list[tuple[int, int]] = Field(default_factory=list)


Message = TileDelta | TileState | AgentStatus | ProprioFrames | AppliedList | FusedUpdates
MESSAGE_TYPES: dict[str, type[_Model]] = {
    cls.KIND: cls for cls in (TileDelta, TileState, AgentStatus, ProprioFrames, AppliedList, FusedUpdates)
}
