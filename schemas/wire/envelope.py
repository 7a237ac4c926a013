"""The frame around every message body: ``v`` (the schema version), ``kind``, the byte limit of the
kind, and the conversion of pydantic's errors into :class:`WireError` (reason and field kept)."""

from __future__ import annotations

from typing import Any

import msgpack
from pydantic import BaseModel, ValidationError

from schemas import limits
from schemas.errors import WireError
from schemas.messages import (
    MESSAGE_TYPES,
    AgentStatus,
    AppliedList,
    FusedUpdates,
    ProprioFrames,
    Task,
    TileDelta,
    TileState,
)

BYTE_LIMITS: dict[str, int] = {
    TileDelta.KIND: limits.MAX_TILE_BYTES,
    TileState.KIND: limits.MAX_TILE_BYTES,
    AgentStatus.KIND: limits.MAX_STATUS_BYTES,
    ProprioFrames.KIND: limits.MAX_PROPRIO_BYTES,
    AppliedList.KIND: limits.MAX_SMALL_BYTES,
    FusedUpdates.KIND: limits.MAX_SMALL_BYTES,
    Task.KIND: limits.MAX_SMALL_BYTES,
}
"""Bytes at most, per kind."""
MAX_ANY_BYTES = max(BYTE_LIMITS.values())


def kind_of(cls: type[BaseModel]) -> str:
    """The wire kind of a message class; TypeError for anything that is not a wire message."""
    kind = getattr(cls, "KIND", None)
    if not isinstance(kind, str) or kind not in MESSAGE_TYPES:
        raise TypeError(f"not a wire message: {cls.__name__}")
    return kind


def pack(kind: str, body: dict[str, Any]) -> bytes:
    """The framed msgpack bytes of a body; WireError ``too_large`` above the kind's byte limit (never
    produce what every decoder must reject)."""
    data: bytes = msgpack.packb({"v": limits.SCHEMA_VERSION, "kind": kind, **body}, use_bin_type=True)
    if len(data) > BYTE_LIMITS[kind]:
        raise WireError("too_large", f"{len(data)} bytes > {BYTE_LIMITS[kind]} for {kind}")
    return data


def as_bytes(data: Any) -> bytes:
    """Payload bytes from whatever a transport hands over; WireError ``undecodable`` otherwise."""
    if isinstance(data, bytes):
        return data
    if isinstance(data, bytearray | memoryview):
        return bytes(data)
    if isinstance(data, int | str):  # bytes(5) would be five zero bytes, bytes("x") a TypeError
        raise WireError("undecodable", f"expected bytes, got {type(data).__name__}")
    try:
        return bytes(data)  # e.g. zenoh.ZBytes
    except (TypeError, ValueError) as err:
        raise WireError("undecodable", f"expected bytes, got {type(data).__name__} ({err})") from None


def unpack(raw_bytes: bytes) -> tuple[type[BaseModel], dict[str, Any]]:
    """The message class and the body (``v`` and ``kind`` removed) of framed bytes; WireError for a
    frame off-contract: too large, not a msgpack map, wrong version, unknown kind, non-string keys."""
    if len(raw_bytes) > MAX_ANY_BYTES:
        raise WireError("too_large", f"{len(raw_bytes)} bytes > {MAX_ANY_BYTES}, the largest message of any kind")
    try:
        body = msgpack.unpackb(raw_bytes, raw=False, strict_map_key=True, use_list=True)
    except Exception as err:  # msgpack raises several unrelated types for bad input
        raise WireError("undecodable", f"not a msgpack message ({type(err).__name__}: {err})") from None
    if not isinstance(body, dict):
        raise WireError("undecodable", f"top level is {type(body).__name__}, a map is required")
    version = body.pop("v", None)
    if type(version) is not int or version != limits.SCHEMA_VERSION:  # True == 1 in Python
        raise WireError(
            "schema_version", f"v = {version!r}, this build reads v = {limits.SCHEMA_VERSION}", "v"
        )
    kind = body.pop("kind", None)
    cls = MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise WireError("kind", f"unknown kind {kind!r} (known: {sorted(MESSAGE_TYPES)})", "kind")
    if len(raw_bytes) > BYTE_LIMITS[kind]:
        raise WireError("too_large", f"{len(raw_bytes)} bytes > {BYTE_LIMITS[kind]} for {kind}")
    if any(not isinstance(key, str) for key in body):
        raise WireError("invalid", f"non-string field names {[k for k in body if not isinstance(k, str)]}")
    return cls, body


def from_validation_error(err: ValidationError) -> WireError:
    """pydantic's first error as a WireError (``non_finite`` when it is about finiteness)."""
    first = err.errors()[0]
    field = ".".join(str(part) for part in first["loc"]) or None
    reason = "non_finite" if "finite" in first["msg"] else "invalid"
    return WireError(reason, first["msg"], field)
