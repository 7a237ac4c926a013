"""Who may call which REST route: bearer tokens with the roles ``read`` < ``write`` < ``admin``
(docs/security.md).

Every route declares its role where it is defined, with a dependency on its router
(``APIRouter(dependencies=[Depends(require("read"))])``), and :data:`ROUTE_ROLES` lists the same role
for every route in one table; ``tests/fusion_server/test_rest_auth.py`` checks that the two agree, that
no route of the app is missing from the table and that docs/security.md shows the same table.

The decision (:func:`decide`), given the security file of ``--auth`` (``app.state.auth``):

- no security file: every route is open (the defaults listen on loopback only; beyond it, the CLI warns);
- ``open`` routes never ask for a token;
- a presented token that is unknown is a 401, even where none is needed (a client with a wrong or
  revoked token learns it at once rather than seeing partial data);
- no token: a 401, except on ``read`` routes when ``[rest] public_read = true``;
- a known token whose role ranks below the route's: a 403.

HTTP requests present ``Authorization: Bearer <token>``. Browsers cannot set headers on a WebSocket, so
the live endpoint also takes the token as one of the offered subprotocols, ``bearer.<base64url(token)>``
next to :data:`WS_SUBPROTOCOL`; the server then accepts :data:`WS_SUBPROTOCOL`, never echoing the token.
Query strings end up in logs and are never read for tokens. A refused WebSocket is closed before it is
accepted, with :data:`WS_CLOSE_UNAUTHORIZED` or :data:`WS_CLOSE_FORBIDDEN`.

Error messages name the route's role and the token's role, never the token. (No ``from __future__
import annotations`` here: FastAPI reads the annotations of :meth:`Requirement.__call__` at run time.)
"""

import base64
import binascii
from typing import Literal

from fastapi import WebSocketException
from fastapi.security import HTTPBearer
from starlette.requests import HTTPConnection

from fusion_server.auth_file import ROLE_RANK, AuthFile, Role
from fusion_server.errors import FusionError

Access = Literal["open", "read", "write", "admin"]
"""What a route needs: nothing, or a token of at least that role."""

ROUTE_ROLES: dict[tuple[str, str], Access] = {
    ("GET", "/"): "open",
    ("GET", "/docs"): "open",
    ("GET", "/docs/oauth2-redirect"): "open",
    ("GET", "/redoc"): "open",
    ("GET", "/openapi.json"): "open",
    ("GET", "/api/v1/health"): "open",
    ("GET", "/metrics"): "read",
    ("GET", "/api/v1/missions"): "read",
    ("GET", "/api/v1/missions/{m}"): "read",
    ("GET", "/api/v1/missions/{m}/layers/{layer}"): "read",
    ("GET", "/api/v1/missions/{m}/cell"): "read",
    ("POST", "/api/v1/missions/{m}/paths/evaluate"): "read",
    ("POST", "/api/v1/missions/{m}/paths/compare"): "read",
    ("POST", "/api/v1/missions/{m}/paths/plan"): "read",
    ("GET", "/api/v1/missions/{m}/agents"): "read",
    ("GET", "/api/v1/missions/{m}/agents/{agent}"): "read",
    ("GET", "/api/v1/missions/{m}/tasks"): "read",
    ("GET", "/api/v1/missions/{m}/coverage"): "read",
    ("WS", "/api/v1/missions/{m}/live"): "read",
    ("PUT", "/api/v1/missions/{m}/tasks/{agent}"): "write",
    ("GET", "/api/v1/dead-letters"): "admin",
    ("DELETE", "/api/v1/missions/{m}"): "admin",
}
"""The role of every route, ``(method, path template)`` → access (``WS`` for the WebSocket). The one
table: docs/security.md shows it, a test holds the routers' declarations to it."""

WS_SUBPROTOCOL = "scoutmap.v1"
"""The subprotocol a live client offers (with its ``bearer.<token>`` entry) and the server accepts."""
WS_TOKEN_PREFIX = "bearer."
WS_CLOSE_UNAUTHORIZED = 4401
"""WebSocket close code for a missing or unknown token (4000-4999 are the application's; 4401 mirrors
HTTP 401)."""
WS_CLOSE_FORBIDDEN = 4403
"""WebSocket close code for a token whose role is too weak (mirrors HTTP 403)."""


class AuthError(FusionError):
    """A request refused by the role check; ``status`` is 401 or 403 (see http_errors)."""

    status = 401


class Unauthorized(AuthError):
    """No token where one is needed, or a token the server does not know."""

    status = 401


class Forbidden(AuthError):
    """A valid token whose role ranks below the route's."""

    status = 403


def decide(auth: AuthFile | None, need: Access, token: str | None) -> Role | None:
    """The role granted to ``token`` on a route needing ``need`` (None when no role is needed or the
    route is read publicly); raises :class:`Unauthorized` or :class:`Forbidden` (module docstring)."""
    if auth is None or need == "open":
        return None
    role = auth.role_of(token)
    if token and role is None:
        raise Unauthorized("the bearer token is not valid (unknown or revoked)")
    if role is None:
        if need == "read" and auth.rest.public_read:
            return None
        raise Unauthorized(f"this route needs a bearer token of role {need!r} or stronger "
                           "(header Authorization: Bearer <token>)")
    if ROLE_RANK[role] < ROLE_RANK[need]:
        raise Forbidden(f"this route needs role {need!r}; the token's role is {role!r}")
    return role


def bearer_of_header(value: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header (scheme case-insensitive), None without
    the header; :class:`Unauthorized` for another scheme or an empty token."""
    if value is None:
        return None
    scheme, _, token = value.strip().partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        raise Unauthorized("the Authorization header must be 'Bearer <token>'")
    return token


def encode_ws_token(token: str) -> str:
    """The subprotocol entry that carries ``token`` (base64url without padding: a subprotocol may only
    hold HTTP token characters)."""
    return WS_TOKEN_PREFIX + base64.urlsafe_b64encode(token.encode()).decode().rstrip("=")


def ws_subprotocols(conn: HTTPConnection) -> list[str]:
    """The subprotocols a WebSocket client offered, in its order."""
    offered = conn.headers.get("sec-websocket-protocol", "")
    return [p.strip() for p in offered.split(",") if p.strip()]


def bearer_of_subprotocols(offered: list[str]) -> str | None:
    """The token carried in a ``bearer.<base64url>`` subprotocol, None without one."""
    for entry in offered:
        if entry.startswith(WS_TOKEN_PREFIX):
            text = entry[len(WS_TOKEN_PREFIX):]
            try:
                return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4)).decode()
            except (binascii.Error, UnicodeDecodeError):
                raise Unauthorized("the bearer subprotocol is not base64url") from None
    return None


def presented_token(conn: HTTPConnection) -> str | None:
    """The token a request presents: its Authorization header, or (WebSocket only) its subprotocol."""
    header = bearer_of_header(conn.headers.get("authorization"))
    if header is not None or conn.scope["type"] != "websocket":
        return header
    return bearer_of_subprotocols(ws_subprotocols(conn))


class Requirement(HTTPBearer):
    """The dependency ``require(role)`` returns. An :class:`HTTPBearer` subclass so that OpenAPI (and so
    ``/docs``' *Authorize* button) documents the bearer scheme on every route that carries it; its call
    is our own, so that it serves HTTP and WebSocket alike and keeps FastAPI's own 403 out of the API."""

    def __init__(self, role: Access) -> None:
        super().__init__(scheme_name="bearer", auto_error=False,
                         description="a token of the security file's [rest.tokens] (docs/security.md)")
        self.role: Access = role

    async def __call__(self, conn: HTTPConnection) -> Role | None:  # type: ignore[override]
        auth: AuthFile | None = getattr(conn.app.state, "auth", None)
        try:
            return decide(auth, self.role, presented_token(conn))
        except AuthError as err:
            if conn.scope["type"] == "websocket":
                code = WS_CLOSE_FORBIDDEN if isinstance(err, Forbidden) else WS_CLOSE_UNAUTHORIZED
                raise WebSocketException(code=code, reason=str(err)) from None
            raise

    def __repr__(self) -> str:
        return f"require({self.role!r})"


def require(role: Access) -> Requirement:
    """The dependency a router (or route) declares its role with: ``Depends(require("read"))``."""
    return Requirement(role)
