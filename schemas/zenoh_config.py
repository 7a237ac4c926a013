"""The one Zenoh configuration builder, as plain JSON5 text (no zenoh import: schemas stays light).

``zenoh.Config.from_json5(zenoh_config_json(...))`` in the programs that open sessions. Multicast
scouting is off whenever endpoints are explicit: scouts and servers find each other through the
endpoints they are given, never by chance on the LAN (and multicast does not cross Docker bridges).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Literal

ZenohMode = Literal["router", "peer", "client"]


def zenoh_config_json(
    mode: ZenohMode,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast: bool | None = None,
) -> str:
    """JSON5 config for ``zenoh.Config.from_json5``."""
    cfg: dict[str, object] = {"mode": mode}
    if listen:
        cfg["listen"] = {"endpoints": list(listen)}
    if connect:
        cfg["connect"] = {"endpoints": list(connect)}
    if multicast is None:
        multicast = not (listen or connect)
    cfg["scouting"] = {"multicast": {"enabled": bool(multicast)}}
    return json.dumps(cfg)
