"""``Allow`` on a 405: every method the path answers, not only the first route's.

FastAPI makes one route per path and method; Starlette answers a method no route of a
path takes with 405 and the ``Allow`` of the first route that matched the path. The
handler installed here asks the router, for each HTTP method, whether a route takes the
path with it (``BaseRoute.matches``, the public interface, whatever nests the routes),
and lists those.
"""
from __future__ import annotations

from collections.abc import Awaitable, Callable

from fastapi import FastAPI, Request
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.routing import Match

Handler = Callable[[Request, Exception], Awaitable[Response]]

#: The methods a route may take (RFC 9110 section 9, without CONNECT and TRACE).
HTTP_METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")


def allowed_methods(app: FastAPI, request: Request) -> list[str]:
    """The methods some route of ``app`` takes ``request``'s path with."""
    return [method for method in HTTP_METHODS
            if any(route.matches({**request.scope, "method": method})[0] is Match.FULL
                   for route in app.router.routes)]


def install_allow_header(app: FastAPI) -> None:
    """Wrap the app's handler of HTTP errors (installed before) so that a 405 names every
    method of its path."""
    handler: Handler = app.exception_handlers[StarletteHTTPException]  # type: ignore[assignment]

    async def handle(request: Request, exc: Exception) -> Response:
        if isinstance(exc, StarletteHTTPException) and exc.status_code == 405:
            methods = allowed_methods(app, request)
            if methods:
                exc.headers = {**(exc.headers or {}), "Allow": ", ".join(methods)}
        return await handler(request, exc)

    app.add_exception_handler(StarletteHTTPException, handle)
