"""``fusion-server``: the fusion server's command line (flags > ``SCOUTMAP_<FLAG>`` > ``--config`` TOML).

Argument parsing is kept apart from :func:`serve` (as zenoh-python's examples do), so the demo and tests
can run the server from Python with a settings object. SIGINT and SIGTERM shut down gracefully: uvicorn
stops accepting requests, the lifespan stops the FusionService (Zenoh closed, ingest drained, final
commit), and the process exits 0.

The HTTP socket is bound *before* the service starts, so a busy port fails fast with a clear message
instead of after Zenoh and the store are already open.
"""

from __future__ import annotations

import argparse
import logging
import signal
import socket
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

import uvicorn

from fusion_server.app import create_app
from fusion_server.errors import SettingsError
from fusion_server.settings import FusionSettings, load_settings
from schemas.limits import GIA_SUPPORT_POLICIES

log = logging.getLogger("fusion_server")
EXIT_OK, EXIT_USAGE, EXIT_STARTUP = 0, 2, 3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fusion-server",
        description="Fuse the scouts' terrain maps (Zenoh ingest, SQLite store) and serve them over HTTP "
                    "(REST, WebSocket, dashboard). Every flag can also be set as SCOUTMAP_<FLAG> or in the "
                    "--config TOML file; flags win over the environment, which wins over the file.",
    )
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint the embedded router listens on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="join this Zenoh router instead of being one (repeatable)")
    p.add_argument("--mode", choices=("router", "peer", "client"), help="override the Zenoh mode choice")
    p.add_argument("--http", metavar="HOST:PORT", help="REST/WebSocket address (default 127.0.0.1:8000)")
    p.add_argument("--db", type=Path, metavar="FILE", help="SQLite store (default ./scoutmap.sqlite)")
    p.add_argument("--res", type=float, metavar="M", help="cell size of new missions, metres (default 0.25)")
    p.add_argument("--gia-support", choices=GIA_SUPPORT_POLICIES, help="GIA support policy of new missions")
    p.add_argument("--config", type=Path, metavar="TOML", help="settings file (keys named like the flags)")
    p.add_argument("--log-level", metavar="LEVEL", help="Python logging level (default info)")
    return p


def settings_from_args(args: argparse.Namespace) -> FusionSettings:
    return load_settings(
        args.config, listen=args.listen, connect=args.connect, mode=args.mode, http=args.http, db=args.db,
        res=args.res, gia_support=args.gia_support, log_level=args.log_level,
    )


def _bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket for uvicorn (IPv4 or IPv6, as the host resolves)."""
    family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                      flags=socket.AI_PASSIVE)[0]
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


def serve(settings: FusionSettings) -> int:
    """Run the server until SIGINT/SIGTERM; the exit code."""
    host, port = settings.http_host_port
    try:
        sock = _bind(host, port)
    except OSError as err:
        log.error("cannot listen on http %s: %s", settings.http, err)
        return EXIT_STARTUP
    app = create_app(settings)
    config = uvicorn.Config(app, log_level=settings.log_level.lower(), lifespan="on", access_log=False)
    server = uvicorn.Server(config)

    # uvicorn re-raises the signal that stopped it once it has shut down; a no-op handler of ours is what
    # it restores first, so that re-raise ends here and the process exits 0.
    def _after_shutdown(signum: int, frame: FrameType | None) -> None:
        log.debug("signal %d after shutdown", signum)

    previous = {sig: signal.signal(sig, _after_shutdown) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        log.info("fusion-server: http://%s:%d/ (docs at /docs)", host, sock.getsockname()[1])
        server.run(sockets=[sock])
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        sock.close()
        app.state.service.stop()  # idempotent; covers a startup that failed half-way
    if not server.started:
        log.error("fusion-server did not start (see the errors above)")
        return EXIT_STARTUP
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        settings = settings_from_args(args)
        settings.http_host_port  # noqa: B018 - validate host:port before anything starts
        if not isinstance(logging.getLevelName(settings.log_level.upper()), int):
            raise SettingsError(f"log level {settings.log_level!r} is not a logging level name")
    except SettingsError as err:
        print(f"fusion-server: {err}", file=sys.stderr)
        return EXIT_USAGE
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return serve(settings)


if __name__ == "__main__":
    sys.exit(main())
