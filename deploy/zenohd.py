"""The real Zenoh router, ``zenohd``: where it is, and how to build it.

``make zenohd`` runs ``python -m deploy.zenohd build``: ``cargo install zenohd --version
1.10.2 --locked`` into a cache folder outside the clone (``~/.cache/scoutmap/zenohd-1.10.2`` unless
``SCOUTMAP_ZENOHD_ROOT`` says otherwise), so every clone on the machine reuses one build.
``SCOUTMAP_ZENOHD`` names a binary to use instead.

It also runs the router: :func:`router_flags` (the command line, the same for a container of the
official ``eclipse/zenoh`` image and for a local process), :func:`router_config` (the JSON5 file for
whatever has no flag: link retries, and the authentication and access control the security work adds)
and :class:`ZenohdRouter` (start, stop, restart on a fixed port, readiness). :func:`wait_linked` tells
when two routers route to each other.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.process import ManagedProcess, ProcessFailed

ZENOHD_VERSION = "1.10.2"
"""The router version: the same minor version as the eclipse-zenoh Python package."""
INSTALL_HINT = "zenohd is missing: run `make zenohd` (cargo install zenohd --version 1.10.2 --locked)"


class ZenohdUnavailable(RuntimeError):
    """No ``zenohd`` binary (the message says how to build one)."""


def install_root() -> Path:
    """Where ``make zenohd`` installs (``SCOUTMAP_ZENOHD_ROOT`` or the user's cache)."""
    default = Path.home() / ".cache" / "scoutmap" / f"zenohd-{ZENOHD_VERSION}"
    return Path(os.environ.get("SCOUTMAP_ZENOHD_ROOT", default))


def find_zenohd() -> Path:
    """The ``zenohd`` binary to run: ``SCOUTMAP_ZENOHD``, else the cache build."""
    explicit = os.environ.get("SCOUTMAP_ZENOHD")
    candidate = Path(explicit) if explicit else install_root() / "bin" / "zenohd"
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate
    raise ZenohdUnavailable(INSTALL_HINT)


def build() -> Path:
    """Build (or reuse) the cached router; returns its path."""
    try:
        return find_zenohd()
    except ZenohdUnavailable:
        pass
    cargo = shutil.which("cargo") or str(Path.home() / ".cargo" / "bin" / "cargo")
    root = install_root()
    root.mkdir(parents=True, exist_ok=True)
    subprocess.run([cargo, "install", "zenohd", "--version", ZENOHD_VERSION, "--locked", "--root", str(root)],
                   check=True)
    return find_zenohd()


# ---- running a router ------------------------------------------------------------------------------

LINK_RETRY_MS = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How often a router retries an endpoint it is told to connect to (also after the link was lost): at
most every second, so a healed partition is routed again within about a second instead of the default
back-off of several seconds."""


def router_flags(listen: Sequence[str], connect: Sequence[str] = (), rest_http_port: int | None = None) -> list[str]:
    """zenohd's command-line flags for a router listening on ``listen`` and meshed with ``connect``.
    Multicast scouting stays off: routers and clients find each other through explicit endpoints only
    (multicast does not cross a Docker bridge, and a test must never join a neighbour's router)."""
    flags: list[str] = []
    for endpoint in listen:
        flags += ["--listen", endpoint]
    for endpoint in connect:
        flags += ["--connect", endpoint]
    flags.append("--no-multicast-scouting")
    if rest_http_port is not None:
        flags += ["--rest-http-port", str(rest_http_port)]
    return flags


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """``extra`` merged into ``base`` (nested tables merged key by key, anything else replaced)."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def router_config(extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The router's config file (JSON, which is JSON5) for what :func:`router_flags` cannot say: the link
    retry period, plus ``extra`` (e.g. ``transport.auth`` and ``access_control``), merged over it."""
    base: dict[str, Any] = {
        "mode": "router",
        "connect": {"retry": dict(LINK_RETRY_MS)},
        "listen": {"retry": dict(LINK_RETRY_MS)},
        "scouting": {"multicast": {"enabled": False}},
    }
    return _merge(base, extra or {})


def tcp_port(endpoint: str) -> tuple[str, int]:
    """Host and port of a ``tcp/host:port`` endpoint."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto not in {"tcp", "tls"} or not host or not port.isdigit():
        raise ValueError(f"endpoint {endpoint!r} is not tcp/host:port")
    return host, int(port)


def port_open(host: str, port: int) -> bool:
    """True when something accepts TCP connections on ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


@dataclass
class ZenohdRouter:
    """One ``zenohd`` process in ``folder`` (its config file and log), listening on ``listen`` (fixed
    ports, so a restarted router is found again at the same endpoint) and connecting to ``connect``."""

    name: str
    folder: Path
    listen: Sequence[str]
    connect: Sequence[str] = ()
    config_extra: Mapping[str, Any] | None = None
    env: Mapping[str, str] | None = None
    binary: Path = field(default_factory=find_zenohd)
    process: ManagedProcess = field(init=False)

    def __post_init__(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        config = self.folder / f"{self.name}.json5"
        config.write_text(json.dumps(router_config(self.config_extra), indent=2))
        argv = [str(self.binary), "--config", str(config), *router_flags(self.listen, self.connect)]
        env = dict(self.env if self.env is not None else os.environ)
        env.setdefault("RUST_LOG", "warn")
        self.process = ManagedProcess(self.name, argv, self.folder / f"{self.name}.log", env=env)

    @property
    def endpoint(self) -> str:
        """The first listen endpoint: where clients connect."""
        return self.listen[0]

    def start(self, timeout_s: float = 30.0) -> ZenohdRouter:
        """Start and wait until the first endpoint accepts connections."""
        self.process.start()
        host, port = tcp_port(self.endpoint)
        deadline = time.monotonic() + timeout_s
        while not port_open(host, port):
            self.process.check_running()
            if time.monotonic() > deadline:
                self.process.kill()
                raise ProcessFailed(f"{self.name} does not listen on {self.endpoint} after {timeout_s} s")
            time.sleep(0.05)
        return self

    def stop(self) -> None:
        """SIGTERM (a router going down cleanly; its links close at once)."""
        self.process.stop(10.0)

    def kill(self) -> None:
        """SIGKILL (a crashed router: its peers notice through the lease)."""
        self.process.kill()

    def __enter__(self) -> ZenohdRouter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def plain_client_json5(endpoint: str) -> str:
    """A Zenoh client config for ``endpoint``, without credentials."""
    from schemas.zenoh_config import zenoh_config_json

    return zenoh_config_json("client", connect=[endpoint])


def wait_linked(publisher_side: str, subscriber_side: str, timeout_s: float = 30.0,
                client_json5: Callable[[str], str] = plain_client_json5) -> bool:
    """True once a query sent through ``publisher_side`` reaches a queryable declared through
    ``subscriber_side``: the two routers route to each other (declarations propagate asynchronously,
    so this polls). Two Zenoh client sessions (configs from ``client_json5``, e.g. with credentials
    on secured routers), closed on the way out."""
    import zenoh  # only here: deploy's other helpers run without the Zenoh package

    key = f"scoutmap-probe/{uuid.uuid4().hex}"
    far = zenoh.Config.from_json5(client_json5(subscriber_side))
    near = zenoh.Config.from_json5(client_json5(publisher_side))
    with zenoh.open(far) as far_session, zenoh.open(near) as near_session:
        queryable = far_session.declare_queryable(key, lambda query: query.reply(key, b"ok"))
        try:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if any(r.ok is not None for r in near_session.get(key, timeout=1.0)):
                    return True
                time.sleep(0.1)
            return False
        finally:
            queryable.undeclare()


if __name__ == "__main__":
    if sys.argv[1:] != ["build"]:
        sys.exit("usage: python -m deploy.zenohd build")
    print(build())
