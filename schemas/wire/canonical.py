"""The canonical tile body as typed msgspec Structs: what the batched decoder reads without msgpack's
generic objects.

``encode`` writes every tile body in one form (docs/design.md "Wire format"): a map of exactly the
twelve header fields and ``layers``, a map from known layer names to maps of exactly that layer's
fields, each raw ``bin`` bytes. :data:`TILE_BODY` decodes exactly that form in one C call, two to three
times faster than ``msgpack.unpackb`` into dicts (no dict and no field-name string per layer). It only
ever *reads*: every value still goes through the same checks as before, headers through the model
(:mod:`schemas.tile_batch`), layer arrays through :mod:`schemas.wire.layer_batch`. Whatever it
refuses (an unknown or missing field, a str or an ext where bytes belong, a bool where an int
belongs) goes through ``decode_as``, which names the problem; ``res`` and ``t`` are read as
``float | int`` so that an int there (not canonical) is seen and sent the same way. A repeated key
keeps its last value, as ``msgpack.unpackb`` does.
"""

from __future__ import annotations

from typing import Any

import msgspec

from schemas import limits
from schemas.messages import SlipLayer, StatsLayer

__all__ = ["LAYERS_STRUCT", "LAYER_FIELDS", "TILE_BODY", "UNSET", "layer_struct"]

UNSET: Any = msgspec.UNSET
"""A layer absent from a body."""
LAYER_FIELDS: dict[str, tuple[str, ...]] = {
    name: tuple((SlipLayer if name == limits.SLIP_LAYER else StatsLayer).DTYPES) for name in limits.LAYERS}
"""Each layer's wire fields in DTYPES order (``k`` first)."""


def layer_struct(name: str) -> type[msgspec.Struct]:
    """The Struct of one layer: exactly its fields, each ``bin`` bytes."""
    return msgspec.defstruct(f"Wire_{name}", [(f, bytes) for f in LAYER_FIELDS[name]],
                             forbid_unknown_fields=True)


LAYERS_STRUCT: type[msgspec.Struct] = msgspec.defstruct(
    "WireLayers", [(name, layer_struct(name) | msgspec.UnsetType, msgspec.UNSET) for name in limits.LAYERS],
    forbid_unknown_fields=True)
"""A body's ``layers`` map: known names only (absent = UNSET)."""

_BODY_FIELDS: list[tuple[str, Any]] = [
    ("v", int), ("kind", str), ("mission", str), ("agent", str), ("epoch", int), ("tile", tuple[int, int]),
    ("res", float | int), ("T", int), ("seq", int), ("t", float | int), ("gia_support", str),
    ("layers", LAYERS_STRUCT)]
TILE_BODY: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(
    msgspec.defstruct("WireTileBody", _BODY_FIELDS, forbid_unknown_fields=True))
"""``TILE_BODY.decode(payload)``: a TileDelta's or TileState's canonical body, or an exception for
anything else (then the codec judges it)."""
