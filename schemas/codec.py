"""Stateless msgpack codec of the wire format (DESIGN.md): ``encode(model) -> bytes``, ``decode(bytes) -> model``.

Bulk arrays travel as raw little-endian bytes (msgpack ``bin``); small fixed vectors as lists. Every
violation of the contract raises :class:`WireError` naming the field, so the fusion server can count
rejects by reason and keep them for inspection.
"""

from __future__ import annotations

from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

from schemas import limits
from schemas.errors import WireError
from schemas.messages import (
    MESSAGE_TYPES,
    AgentStatus,
    AppliedList,
    FusedUpdates,
    ProprioFrames,
    SlipLayer,
    StatsLayer,
    TileDelta,
    TileState,
    _TileBase,
)

__all__ = ["WireError", "decode", "decode_as", "encode"]

M = TypeVar("M", bound=BaseModel)

_BYTE_LIMITS = {
    TileDelta.KIND: limits.MAX_TILE_BYTES,
    TileState.KIND: limits.MAX_TILE_BYTES,
    AgentStatus.KIND: limits.MAX_STATUS_BYTES,
    ProprioFrames.KIND: limits.MAX_PROPRIO_BYTES,
    AppliedList.KIND: limits.MAX_SMALL_BYTES,
    FusedUpdates.KIND: limits.MAX_SMALL_BYTES,
}
_MAX_ANY = max(_BYTE_LIMITS.values())


# ---- encode ---------------------------------------------------------------------------------------

def _bin(array: np.ndarray, dtype: str) -> bytes:
    return np.ascontiguousarray(array, dtype=dtype).tobytes()


def _encode_tile(msg: _TileBase) -> dict[str, Any]:
    layers: dict[str, Any] = {
        name: {field: _bin(getattr(layer, field), dtype) for field, dtype in StatsLayer.DTYPES.items()}
        for name, layer in msg.layers.items()
    }
    if msg.slip is not None:
        layers[limits.SLIP_LAYER] = {
            field: _bin(getattr(msg.slip, field), dtype) for field, dtype in SlipLayer.DTYPES.items()
        }
    return {
        "mission": msg.mission, "agent": msg.agent, "epoch": msg.epoch, "tile": list(msg.tile),
        "res": msg.res, "T": msg.T, "seq": msg.seq, "t": msg.t, "gia_support": msg.gia_support,
        "layers": layers,
    }


def _encode_frames(msg: ProprioFrames) -> dict[str, Any]:
    out: dict[str, Any] = {
        "mission": msg.mission, "agent": msg.agent, "robot": msg.robot, "n": msg.n,
        "joints": list(msg.joints), "feet": list(msg.feet), "gravity": msg.gravity,
        "gait_period": msg.gait_period,
    }
    for name, (dtype, _) in ProprioFrames.ARRAYS.items():
        out[name] = _bin(getattr(msg, name), dtype)
    for name, (dtype, _) in ProprioFrames.OPTIONAL_ARRAYS.items():
        value = getattr(msg, name)
        if value is not None:
            out[name] = _bin(value, dtype)
    return out


def _encode_body(msg: BaseModel) -> dict[str, Any]:
    if isinstance(msg, _TileBase):
        return _encode_tile(msg)
    if isinstance(msg, ProprioFrames):
        return _encode_frames(msg)
    body = msg.model_dump(mode="python")
    return _lists(body)


def _lists(value: Any) -> Any:
    """Tuples to lists, recursively (msgpack writes both as arrays; this keeps dumps plain)."""
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_lists(v) for v in value]
    return value


def encode(msg: BaseModel) -> bytes:
    """The msgpack bytes of a message model."""
    kind = getattr(type(msg), "KIND", None)
    if kind not in MESSAGE_TYPES:
        raise TypeError(f"not a wire message: {type(msg).__name__}")
    body = {"v": limits.SCHEMA_VERSION, "kind": kind, **_encode_body(msg)}
    return msgpack.packb(body, use_bin_type=True)


# ---- decode ---------------------------------------------------------------------------------------

def _array(raw: Any, dtype: str, tail: tuple[int, ...], field: str) -> np.ndarray:
    if not isinstance(raw, bytes | bytearray):
        raise WireError("invalid", f"expected raw bytes (bin), got {type(raw).__name__}", field)
    item = np.dtype(dtype).itemsize * int(np.prod(tail, dtype=np.int64))
    if len(raw) % item:
        raise WireError("invalid", f"{len(raw)} bytes is not a multiple of {item}", field)
    return np.frombuffer(raw, dtype=dtype).reshape((-1, *tail))


def _decode_layer(raw: Any, cls: type[StatsLayer] | type[SlipLayer], field: str) -> Any:
    if not isinstance(raw, dict):
        raise WireError("invalid", "a layer must be a map", field)
    missing = [name for name in cls.DTYPES if name not in raw]
    if missing:
        raise WireError("invalid", f"missing {missing}", field)
    extra = [name for name in raw if name not in cls.DTYPES]
    if extra:
        raise WireError("invalid", f"unknown fields {extra}", field)
    arrays = {name: _array(raw[name], dtype, (), f"{field}.{name}") for name, dtype in cls.DTYPES.items()}
    try:
        return cls(**arrays)
    except WireError as err:
        raise WireError(err.reason, err.message, f"{field}.{err.field}") from None


def _tile_fields(body: dict[str, Any]) -> dict[str, Any]:
    layers = body.pop("layers", {})
    if not isinstance(layers, dict):
        raise WireError("invalid", "must be a map of layers", "layers")
    stats: dict[str, StatsLayer] = {}
    slip = None
    for name, raw in layers.items():
        if name == limits.SLIP_LAYER:
            slip = _decode_layer(raw, SlipLayer, f"layers.{name}")
        elif name in limits.STATS_LAYERS:
            stats[name] = _decode_layer(raw, StatsLayer, f"layers.{name}")
        else:
            raise WireError("invalid", f"unknown layer {name!r} (known: {limits.LAYERS})", "layers")
    if isinstance(body.get("tile"), list):
        body["tile"] = tuple(body["tile"])
    return {**body, "layers": stats, "slip": slip}


def _frames_fields(body: dict[str, Any]) -> dict[str, Any]:
    for name, (dtype, tail) in {**ProprioFrames.ARRAYS, **ProprioFrames.OPTIONAL_ARRAYS}.items():
        if name in body and body[name] is not None:
            body[name] = _array(body[name], dtype, tail, name)
    return body


def _from_validation_error(err: ValidationError) -> WireError:
    first = err.errors()[0]
    field = ".".join(str(part) for part in first["loc"]) or None
    reason = "non_finite" if "finite" in first["msg"] else "invalid"
    return WireError(reason, first["msg"], field)


def decode(data: bytes | bytearray | memoryview) -> Any:
    """The message model of ``data``; raises :class:`WireError` for anything off-contract."""
    raw_bytes = bytes(data)
    if len(raw_bytes) > _MAX_ANY:
        raise WireError("too_large", f"{len(raw_bytes)} bytes > {_MAX_ANY}")
    try:
        body = msgpack.unpackb(raw_bytes, raw=False, strict_map_key=True, use_list=True)
    except Exception as err:  # msgpack raises several unrelated types for bad input
        raise WireError("undecodable", f"not a msgpack message ({type(err).__name__}: {err})") from None
    if not isinstance(body, dict):
        raise WireError("undecodable", f"top level is {type(body).__name__}, a map is required")
    version = body.pop("v", None)
    if version != limits.SCHEMA_VERSION:
        raise WireError("schema_version", f"v = {version!r}, this build reads v = {limits.SCHEMA_VERSION}", "v")
    kind = body.pop("kind", None)
    cls = MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise WireError("kind", f"unknown kind {kind!r} (known: {sorted(MESSAGE_TYPES)})", "kind")
    if len(raw_bytes) > _BYTE_LIMITS[kind]:
        raise WireError("too_large", f"{len(raw_bytes)} bytes > {_BYTE_LIMITS[kind]} for {kind}")
    if cls in (TileDelta, TileState):
        body = _tile_fields(body)
    elif cls is ProprioFrames:
        body = _frames_fields(body)
    try:
        return cls(**body)
    except ValidationError as err:
        raise _from_validation_error(err) from None
    except TypeError as err:  # e.g. a field given as a non-string key
        raise WireError("invalid", str(err)) from None


def decode_as(data: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Decode and require a given message type (e.g. a TileState reply to a state query)."""
    msg = decode(data)
    if not isinstance(msg, cls):
        raise WireError("kind", f"expected {getattr(cls, 'KIND', cls.__name__)}, got {msg.KIND}", "kind")
    return msg
