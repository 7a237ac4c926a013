"""Per-epoch tile states on disk, so a restarted agent can still heal what its previous epoch lost.

Layout: ``<root>/<mission>/<agent>/<epoch>/<tx>_<ty>.tile``, each file the codec bytes of one
:class:`~schemas.messages.TileState` (the wire form: what the queryable replies, byte for byte).

Why one file per tile: a publish period is 0.5 s and only the tiles published in it changed, so each
period rewrites just those (a full tile is ~133 KiB; a whole-epoch file would rewrite every tile every
period). Each write is atomic (``.tmp`` + ``os.replace``): a crash leaves the previous state of a tile
or the new one, never half of one. No fsync per period (it would cost more than the write itself);
after a power loss a tile may be one period older, which the fusion protocol treats as any other lag.

Files that do not decode, or whose mission, agent, epoch or tile disagree with their path, are
skipped and counted in :attr:`StateStore.rejects`: one bad file must not cost the others.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from agent.errors import StateStoreError
from schemas import codec
from schemas.errors import WireError
from schemas.keys import check_id
from schemas.messages import TileState

log = logging.getLogger(__name__)

TileKey = tuple[int, int]
_TILE_FILE = re.compile(r"^(-?[0-9]+)_(-?[0-9]+)\.tile$")
_SUFFIX = ".tile"


@dataclass(frozen=True)
class StoredTile:
    """One tile state of an earlier epoch: its encoded bytes (the reply payload) and its seq."""

    payload: bytes
    seq: int


@dataclass
class HeldEpochs:
    """Earlier epochs loaded from disk: ``{epoch: {(tx, ty): StoredTile}}``, read-only once loaded."""

    epochs: dict[int, dict[TileKey, StoredTile]] = field(default_factory=dict)

    def held(self) -> list[tuple[int, list[tuple[int, int, int]]]]:
        """AgentStatus.held: ``[(epoch, [(tx, ty, seq), ...]), ...]``, oldest epoch first, tiles sorted."""
        return [
            (epoch, [(tx, ty, t.seq) for (tx, ty), t in sorted(tiles.items())])
            for epoch, tiles in sorted(self.epochs.items())
        ]

    def tile_count(self) -> int:
        return sum(len(tiles) for tiles in self.epochs.values())


class StateStore:
    """The state directory of one (mission, agent): writes the live epoch, reads the earlier ones."""

    def __init__(self, root: Path, mission: str, agent: str) -> None:
        self.mission = check_id(mission, "mission")
        self.agent = check_id(agent, "agent")
        self.dir = Path(root) / mission / agent
        self.rejects: dict[str, int] = {}
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StateStoreError(f"state dir {self.dir}: {err}") from None

    def epoch_dir(self, epoch: int) -> Path:
        return self.dir / str(int(epoch))

    def write(self, states: Iterable[TileState]) -> int:
        """Write tile states (each to its own epoch's folder), atomically per tile; returns bytes written."""
        written = 0
        made: set[int] = set()
        for state in states:
            if state.mission != self.mission or state.agent != self.agent:
                raise StateStoreError(f"state of {state.mission}/{state.agent} written to the store of "
                                      f"{self.mission}/{self.agent}")
            folder = self.epoch_dir(state.epoch)
            try:
                if state.epoch not in made:
                    folder.mkdir(parents=True, exist_ok=True)
                    made.add(state.epoch)
                payload = codec.encode(state)
                tx, ty = state.tile
                path = folder / f"{tx}_{ty}{_SUFFIX}"
                tmp = folder / f".{tx}_{ty}{_SUFFIX}.tmp"
                tmp.write_bytes(payload)
                os.replace(tmp, path)
            except OSError as err:
                raise StateStoreError(f"cannot write {folder}: {err}") from None
            written += len(payload)
        return written

    def epochs(self) -> list[int]:
        """Epochs with a folder on disk, oldest first."""
        try:
            names = [p.name for p in self.dir.iterdir() if p.is_dir()]
        except OSError as err:
            raise StateStoreError(f"cannot list {self.dir}: {err}") from None
        return sorted(int(n) for n in names if n.isdigit())

    def _reject(self, reason: str, path: Path, detail: str) -> None:
        self.rejects[reason] = self.rejects.get(reason, 0) + 1
        log.warning("state store: skipping %s (%s: %s)", path, reason, detail)

    def load_epoch(self, epoch: int) -> dict[TileKey, StoredTile]:
        """Every valid tile state of one epoch on disk."""
        out: dict[TileKey, StoredTile] = {}
        folder = self.epoch_dir(epoch)
        try:
            paths = sorted(folder.iterdir())
        except OSError as err:
            raise StateStoreError(f"cannot list {folder}: {err}") from None
        for path in paths:
            match = _TILE_FILE.match(path.name)
            if match is None:
                continue  # .tmp leftovers of a crash, or foreign files
            tile = (int(match.group(1)), int(match.group(2)))
            try:
                payload = path.read_bytes()
                state = codec.decode_as(payload, TileState)
            except OSError as err:
                self._reject("unreadable", path, str(err))
                continue
            except WireError as err:
                self._reject(err.reason, path, str(err))
                continue
            if (state.mission, state.agent, state.epoch, tuple(state.tile)) != (
                self.mission, self.agent, int(epoch), tile
            ):
                self._reject("mismatch", path,
                             f"holds {state.mission}/{state.agent}/{state.epoch}/{state.tile}")
                continue
            if state.seq < 1:
                self._reject("invalid", path, "seq 0")
                continue
            out[tile] = StoredTile(payload=payload, seq=int(state.seq))
        return out

    def load_held(self, exclude_epoch: int | None = None) -> HeldEpochs:
        """Every epoch on disk but ``exclude_epoch`` (the live one); epochs with no valid tile left out."""
        held = HeldEpochs()
        for epoch in self.epochs():
            if epoch == exclude_epoch:
                continue
            tiles = self.load_epoch(epoch)
            if tiles:
                held.epochs[epoch] = tiles
        return held


__all__ = ["HeldEpochs", "StateStore", "StoredTile"]
