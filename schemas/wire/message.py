"""Any one message: ``encode(model) -> bytes``, ``decode(bytes) -> model``, ``decode_as``, by kind.

Each kind's body has one encoder and one decoder (tiles: :mod:`schemas.wire.tile`, frames:
:mod:`schemas.wire.frames`, the small messages: the model's own fields) and one validator, the
model's; the frame is :mod:`schemas.wire.envelope`'s. Every violation of the contract raises
:class:`WireError` naming the field, and nothing else whatever the bytes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from schemas.errors import WireError
from schemas.messages import AgentStatus, ProprioFrames, TileDelta, TileMessage, TileState
from schemas.wire.envelope import as_bytes, from_validation_error, kind_of, pack, unpack
from schemas.wire.frames import decode_frames, encode_frames
from schemas.wire.tile import decode_tile, encode_tile

__all__ = ["decode", "decode_as", "encode"]

M = TypeVar("M", bound=BaseModel)

_BODY_DECODERS: dict[type[BaseModel], Callable[[dict[str, Any]], dict[str, Any]]] = {
    TileDelta: decode_tile, TileState: decode_tile, ProprioFrames: decode_frames,
}
"""Kinds whose body needs more than the model (raw arrays); the others validate as they are."""


_OPTIONAL_FIELDS: dict[type[BaseModel], tuple[str, ...]] = {
    AgentStatus: ("task_target", "task_state", "fallen"),
}
"""Fields added after version 1 that are left out of a body when None, so a status without them is
byte-for-byte what it always was."""


def _lists(value: Any) -> Any:
    """Tuples to lists, recursively (msgpack writes both as arrays; this keeps dumps plain)."""
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_lists(v) for v in value]
    return value


def _encode_body(msg: BaseModel) -> dict[str, Any]:
    if isinstance(msg, TileMessage):
        return encode_tile(msg)
    if isinstance(msg, ProprioFrames):
        return encode_frames(msg)
    body: dict[str, Any] = _lists(msg.model_dump(mode="python"))
    for name in _OPTIONAL_FIELDS.get(type(msg), ()):
        if body.get(name) is None:
            body.pop(name, None)  # absent on the wire: what older peers send and expect
    return body


def encode(msg: BaseModel) -> bytes:
    """The msgpack bytes of a message model; WireError ``too_large`` above its kind's byte limit."""
    return pack(kind_of(type(msg)), _encode_body(msg))


def decode(data: bytes | bytearray | memoryview) -> Any:
    """The message model of ``data``.

    Raises :class:`WireError` for anything off-contract, and nothing else whatever the bytes.
    """
    cls, body = unpack(as_bytes(data))
    try:
        body_decoder = _BODY_DECODERS.get(cls)
        if body_decoder is not None:
            body = body_decoder(body)
        return cls.model_validate(body)
    except ValidationError as err:
        raise from_validation_error(err) from None
    except (TypeError, ValueError, OverflowError, KeyError, IndexError) as err:  # a safety net: never crash
        raise WireError("invalid", f"{type(err).__name__}: {err}") from None


def decode_as(data: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Decode and require a given message type (e.g. a TileState reply to a state query)."""
    msg = decode(data)
    if not isinstance(msg, cls):
        raise WireError("kind", f"expected {getattr(cls, 'KIND', cls.__name__)}, got {msg.KIND}", "kind")
    return msg
