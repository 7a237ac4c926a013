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
import ipaddress
import logging
import signal
import socket
import sys
from collections.abc import Sequence
from types import FrameType

import uvicorn

from fusion_server.app import create_app
from fusion_server.errors import SettingsError
from fusion_server.settings import FusionSettings, load_settings
from fusion_server.zenoh_acl import check_zenoh_security
from schemas.settings_cli import Flag, add_settings_arguments, overrides_from_args

log = logging.getLogger("fusion_server")
EXIT_OK, EXIT_USAGE, EXIT_STARTUP = 0, 2, 3


FLAGS: dict[str, Flag] = {
    "listen": Flag(metavar="ENDPOINT"),
    "connect": Flag(metavar="ENDPOINT"),
    "http": Flag(metavar="HOST:PORT"),
    "db": Flag(metavar="FILE|URL"),
    "auth": Flag(metavar="FILE"),
    "cors_origins": Flag(metavar="ORIGIN"),
    "log_level": Flag(metavar="LEVEL"),
    "zenoh_password_file": Flag(metavar="FILE"),
    "tls_cert": Flag(metavar="PEM"),
    "tls_key": Flag(metavar="PEM"),
    "tls_ca": Flag(metavar="PEM"),
    "field": Flag(metavar="XMIN,YMIN,XMAX,YMAX"),
}
"""The flags' extras: the name ``--res`` kept from before the unit suffix, metavars (the rest is generated
from :class:`~fusion_server.settings.FusionSettings`)."""


def build_parser() -> argparse.ArgumentParser:
    """Every field of :class:`~fusion_server.settings.FusionSettings` as a flag (generated; see ``FLAGS``)."""
    p = argparse.ArgumentParser(
        prog="fusion-server",
        description="Fuse the scouts' terrain maps (Zenoh ingest, SQLite or PostgreSQL store) and serve them over HTTP "
                    "(REST, WebSocket, dashboard). Every flag can also be set as SCOUTMAP_<FLAG> or in the "
                    "--config TOML file; flags win over the environment, which wins over the file.",
    )
    add_settings_arguments(p, FusionSettings, FLAGS)
    return p


def settings_from_args(args: argparse.Namespace) -> FusionSettings:
    """Flags > environment > ``--config`` file > defaults; raises :class:`SettingsError` naming the field."""
    return load_settings(args.config, **overrides_from_args(FusionSettings, args))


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
    try:
        app = create_app(settings)  # reads the --auth security file
    except SettingsError as err:
        sock.close()
        log.error("fusion-server: %s", err)
        return EXIT_USAGE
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
        check_zenoh_security(settings)
    except SettingsError as err:
        print(f"fusion-server: {err}", file=sys.stderr)
        return EXIT_USAGE
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    warn_if_open_beyond_loopback(settings)
    return serve(settings)


def _is_loopback(host: str) -> bool:
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def warn_if_open_beyond_loopback(settings: FusionSettings) -> bool:
    """Without ``--auth`` nothing is authenticated: say so loudly when the server listens beyond loopback
    (the defaults do not; a compose file or an operator may). Returns whether it warned."""
    if settings.auth is not None:
        return False
    hosts = [settings.http_host_port[0]]
    if settings.zenoh_mode != "client":
        hosts += [endpoint.split("/", 1)[-1].rsplit(":", 1)[0] for endpoint in settings.listen]
    exposed = sorted({h for h in hosts if not _is_loopback(h)})
    if exposed:
        logging.getLogger("fusion_server").warning(
            "no --auth: every route and key is open to anyone who reaches %s (docs/security.md)",
            ", ".join(exposed))
    return bool(exposed)


if __name__ == "__main__":
    sys.exit(main())
