"""The one place the fusion server's errors become HTTP responses (docs/design.md: 4xx naming the problem).

================================  ======  =====================================================
raised                            status  when
================================  ======  =====================================================
``NotFoundError``                 404     unknown mission, layer, agent
``RequestError`` (and subclasses) 422     bad parameter or body: inverted bbox, bad stat, over
                                          a size limit (the message names the limit)
FastAPI ``RequestValidationError`` 422    pydantic rejected a parameter or body (NaN included)
``StoreError``                    503     the store failed (the request was fine)
``auth.Unauthorized``             401     no or an unknown bearer token (``WWW-Authenticate``)
``auth.Forbidden``                403     a token whose role is too weak for the route
a body over ``max_body_bytes``    413     :class:`BodyLimit`, before the app reads it
a body that is not JSON           422     ``ValidationError`` like any invalid body
any other exception               500     a bug; logged with its traceback, counted
================================  ======  =====================================================

Every response carries ``{"error": <class>, "detail": <message>}`` and is counted by status in
``app.state.http_errors`` (shown by ``/metrics``). FastAPI's own validation handler is replaced because it
echoes the offending input back, and a NaN input cannot be written as JSON: the echo would turn a 422
into a 500. A body FastAPI cannot parse reaches us as a ``json_invalid`` validation error, or (bytes
that are not UTF-8, which ``json.loads`` refuses with a ``UnicodeDecodeError``) as FastAPI's own 400
``HTTPException``: both become the documented 422 ``ValidationError``, never an undocumented 400 whose
``error`` is a Python class name. Starlette's own answers (unknown route, wrong method) are named by
status (``NotFound``, ``MethodNotAllowed``).
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from fusion_server.auth import AuthError
from fusion_server.errors import FusionError, NotFoundError, RequestError, StoreError

log = logging.getLogger(__name__)


def _count(request: Request, status: int) -> None:
    counter = getattr(request.app.state, "http_errors", None)
    if isinstance(counter, Counter):
        counter[str(status)] += 1


def _respond(request: Request, status: int, error: str, detail: Any,
             headers: dict[str, str] | None = None) -> JSONResponse:
    _count(request, status)
    return JSONResponse(status_code=status, content={"error": error, "detail": detail}, headers=headers)


def _validation_detail(exc: RequestValidationError) -> list[dict[str, Any]]:
    """Location, message and type of each problem; no echo of the input (it may hold NaN)."""
    out = []
    for err in exc.errors():
        out.append({"loc": [str(part) for part in err.get("loc", ())], "msg": str(err.get("msg", "")),
                    "type": str(err.get("type", ""))})
    return out


def status_of(exc: FusionError) -> int:
    if isinstance(exc, AuthError):
        return exc.status
    if isinstance(exc, NotFoundError):
        return 404
    if isinstance(exc, RequestError):
        return 422
    if isinstance(exc, StoreError):
        return 503
    return 400


def install(app: FastAPI) -> None:
    """Register the handlers on ``app`` and create its error counter."""
    app.state.http_errors = Counter()

    @app.exception_handler(FusionError)
    async def _fusion(request: Request, exc: FusionError) -> JSONResponse:
        status = status_of(exc)
        if status >= 500:
            log.error("%s %s: %s", request.method, request.url.path, exc)
        headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
        return _respond(request, status, type(exc).__name__, str(exc), headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        detail = _validation_detail(exc)
        summary = "; ".join(f"{'.'.join(d['loc'])}: {d['msg']}" for d in detail)
        return _respond(request, 422, "ValidationError", {"message": summary, "errors": detail})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and "parsing the body" in str(exc.detail):  # e.g. JSON that is not UTF-8
            message = "body: the request body cannot be read as JSON (UTF-8 text expected)"
            return _respond(request, 422, "ValidationError", {"message": message, "errors": [
                {"loc": ["body"], "msg": message.removeprefix("body: "), "type": "body_unreadable"}]})
        return _respond(request, exc.status_code, _HTTP_NAMES.get(exc.status_code, "HTTPError"), exc.detail,
                        dict(exc.headers) if exc.headers else None)

    @app.exception_handler(Exception)
    async def _bug(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error in %s %s", request.method, request.url.path)
        return _respond(request, 500, "InternalError", f"{type(exc).__name__}: {exc}")


_HTTP_NAMES = {404: "NotFound", 405: "MethodNotAllowed", 413: "PayloadTooLarge"}
"""``error`` of Starlette's own answers (an unknown route, a wrong method), by status."""


class BodyLimit:
    """ASGI middleware: a request body over ``max_bytes`` gets a 413 naming the limit, whether the client
    declared its length (refused before one byte is read) or streams it in chunks (refused once the sum
    passes the limit; the app never sees any of it, so nothing half-read reaches a handler)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers", ())).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(scope, receive, send)
            return
        if declared is not None or scope.get("method") in ("GET", "HEAD", "OPTIONS", "DELETE"):
            await self.app(scope, receive, send)  # a declared length: the server never reads past it
            return
        chunks: list[Message] = []
        total = 0
        while True:
            message = await receive()
            chunks.append(message)
            if message["type"] != "http.request":
                break
            total += len(message.get("body", b""))
            if total > self.max_bytes:
                await self._refuse(scope, receive, send)
                return
            if not message.get("more_body", False):
                break
        replay = iter(chunks)

        async def replayed() -> Message:
            return next(replay, None) or await receive()

        await self.app(scope, replayed, send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        request = Request(scope, receive)
        response = _respond(request, 413, "PayloadTooLarge",
                            f"the request body exceeds the limit of {self.max_bytes} bytes (max_body_bytes)")
        await response(scope, receive, send)
