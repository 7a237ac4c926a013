"""``WS /api/v1/missions/{m}/live``: tile-update and agent-pose events for the dashboard.

The registry calls its listeners from the ingest thread. One :class:`LiveHub` listener per app fans each
event out to the connections of its mission through ``loop.call_soon_threadsafe`` into a bounded
asyncio queue per connection; a slow client loses its *oldest* events (counted), never stalls the
ingest. That is safe for a map view: a ``tiles`` event says which tiles to re-fetch, and the map
version in every event tells a client that it missed some (re-fetch what is on screen).

Protocol (server → client, JSON text frames)::

    {"type": "hello", "mission", "version", "exists", "tiles": n}     first, on connect
    {"type": "tiles", "mission", "version", "tiles": [[tx, ty], ...]} after each merge batch
    {"type": "agent", "mission", "agent", "epoch", "t", "pose": {"p", "q"}, "twist": {"v", "w"}}

A mission that does not exist yet is not an error (a dashboard may open before the first delta): the
hello says ``"exists": false`` with version 0 and events follow once it exists. Client messages are read
and ignored (they only tell us the connection is alive).

Role ``read``: with ``--auth`` the token comes in the ``Authorization`` header or, from a browser, as the
subprotocol ``bearer.<base64url>`` offered next to ``scoutmap.v1`` (:mod:`fusion_server.auth`); a
refused client is closed before the handshake completes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from fastapi import APIRouter, Depends, WebSocket, WebSocketDisconnect

from fusion_server.auth import WS_SUBPROTOCOL, require, ws_subprotocols
from schemas.limits import ID_PATTERN

router = APIRouter(tags=["live"], dependencies=[Depends(require("read"))])
QUEUE_EVENTS = 256
"""Events buffered per connection before the oldest are dropped."""
_ID = re.compile(ID_PATTERN)


@dataclass(eq=False)
class _Subscriber:
    mission: str
    loop: asyncio.AbstractEventLoop
    queue: asyncio.Queue[dict[str, Any]]
    dropped: int = 0


@dataclass
class LiveHub:
    """Fan-out of registry events to WebSocket connections (see the module docstring)."""

    queue_events: int = QUEUE_EVENTS
    counters: Counter[str] = field(default_factory=Counter)
    _subs: set[_Subscriber] = field(default_factory=set)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def on_event(self, event: dict[str, Any]) -> None:
        """Registry listener (ingest thread): hand the event to each matching connection's loop."""
        mission = event.get("mission")
        with self._lock:
            targets = [s for s in self._subs if s.mission == mission]
        for sub in targets:
            try:
                sub.loop.call_soon_threadsafe(self._offer, sub, event)
            except RuntimeError:  # the loop has closed: the connection is gone
                self.counters["ws_closed_loop"] += 1

    def _offer(self, sub: _Subscriber, event: dict[str, Any]) -> None:
        """On the event loop: enqueue, dropping the oldest event when the client lags."""
        if sub.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                sub.queue.get_nowait()
            sub.dropped += 1
            self.counters["ws_dropped"] += 1
        sub.queue.put_nowait(event)

    def subscribe(self, mission: str) -> _Subscriber:
        sub = _Subscriber(mission, asyncio.get_running_loop(), asyncio.Queue(maxsize=self.queue_events))
        with self._lock:
            self._subs.add(sub)
        self.counters["ws_connections"] += 1
        return sub

    def unsubscribe(self, sub: _Subscriber) -> None:
        with self._lock:
            self._subs.discard(sub)

    def clients(self) -> int:
        with self._lock:
            return len(self._subs)


def _text(event: dict[str, Any]) -> str:
    return json.dumps(event, allow_nan=False, default=str)


@router.websocket("/api/v1/missions/{m}/live")
async def live(websocket: WebSocket, m: str) -> None:
    if not _ID.match(m):
        await websocket.close(code=1008, reason=f"mission id must match {ID_PATTERN}")
        return
    hub: LiveHub = websocket.app.state.live
    registry = websocket.app.state.registry
    # a client that offers subprotocols (the dashboard: ours and its bearer entry) must get one back
    await websocket.accept(subprotocol=WS_SUBPROTOCOL if WS_SUBPROTOCOL in ws_subprotocols(websocket) else None)
    sub = hub.subscribe(m)  # before the hello: no event between the two is lost
    try:
        with registry.lock:
            mm = registry.mission(m)
            hello = {"type": "hello", "mission": m, "version": mm.version if mm else 0, "exists": mm is not None,
                     "tiles": len(mm.tiles()) if mm else 0}
        await websocket.send_text(_text(hello))
        reader = asyncio.create_task(_drain_client(websocket))
        try:
            while True:
                getter = asyncio.create_task(sub.queue.get())
                done, _ = await asyncio.wait({getter, reader}, return_when=asyncio.FIRST_COMPLETED)
                if getter not in done:
                    getter.cancel()
                    break
                await websocket.send_text(_text(getter.result()))
                hub.counters["ws_sent"] += 1
        finally:
            reader.cancel()
    except (WebSocketDisconnect, RuntimeError):  # closed while sending
        pass
    finally:
        hub.unsubscribe(sub)


async def _drain_client(websocket: WebSocket) -> None:
    """Read (and ignore) client frames until it disconnects."""
    with contextlib.suppress(WebSocketDisconnect):
        while True:
            message = await websocket.receive()
            if message.get("type") == "websocket.disconnect":
                return
