"""Wire limits of docs/design.md: the one place they are written down. Messages above them are rejected."""

from __future__ import annotations

from typing import Literal, get_args

SCHEMA_VERSION = 1
MAX_CELLS_PER_LAYER = 1024
MAX_TILE_BYTES = 256 * 1024
"""TileDelta and TileState payloads."""
MAX_STATUS_BYTES = 64 * 1024
MAX_PROPRIO_BYTES = 1024 * 1024
MAX_SMALL_BYTES = 1024 * 1024
MAX_TASK_PATH_POINTS = 4096
"""Waypoints in one task message's path at most."""
"""Fusion-server small messages (applied lists, update notices)."""
MAX_TILE_COORD = 2**20
ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
"""Mission and agent ids."""

STATS_LAYERS = ("elevation", "cot", "giim", "giam")
"""Layers kept as CellStats."""
SLIP_LAYER = "slip"
LAYERS = (*STATS_LAYERS, SLIP_LAYER)
LAYER_UNITS = {"elevation": "m", "cot": "1", "giim": "rad", "giam": "m/s²", "slip": "1"}

GiaSupport = Literal["stride", "stance"]
"""The mission's GIA support policy (fixed per mission, like the resolution)."""
GIA_SUPPORT_POLICIES: tuple[GiaSupport, ...] = get_args(GiaSupport)
DEFAULT_GIA_SUPPORT: GiaSupport = "stride"
FEET = ("FL", "FR", "RL", "RR")
N_JOINTS = 12
DEFAULT_RES_M = 0.25
