"""Refusals of audited routes that no route recorded: request validation (422 before
the route runs) and errors raised after the route recorded ``allowed`` (that event
is rolled back with the request's transaction).

An audited route's dependency (:func:`app.api.deps.allow` with ``audit_action``, or
:func:`app.api.deps.audited`) carries its action name as ``audit_action``; the
exception handlers installed here find it on the matched route and, unless the request
recorded a refusal already (:func:`app.audit.service.record_event` marks the request),
append one ``denied`` event in a transaction of its own, naming the caller (the
admitted principal, else whoever the bearer token names, else anonymous), the route
and the reason.
"""
from __future__ import annotations

import uuid
from collections.abc import Awaitable, Callable, Iterator

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from sqlalchemy.orm import Session
from starlette.responses import Response

from app.analysis.errors import InvalidRecording
from app.api.deps import ADMITTED_PRINCIPAL, AUDIT_ACTION, bearer_principal
from app.audit.service import REFUSAL_RECORDED, record_event
from app.auth.principal import Principal
from app.core.db import session_scope
from app.core.errors import AppError
from app.models import Outcome

Handler = Callable[[Request, Exception], Awaitable[Response]]


def _dependencies(dependant: Dependant) -> Iterator[Dependant]:
    for sub in dependant.dependencies:
        yield sub
        yield from _dependencies(sub)


def route_action(request: Request) -> str | None:
    """The audit action of the route ``request`` matched, if it has one."""
    route = request.scope.get("route")
    if not isinstance(route, APIRoute):
        return None
    for sub in _dependencies(route.dependant):
        action = getattr(sub.call, AUDIT_ACTION, None)
        if isinstance(action, str):
            return action
    return None


def _status_and_reason(exc: Exception) -> tuple[int, str]:
    if isinstance(exc, RequestValidationError):
        places = "; ".join(
            f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg', 'invalid')}"
            for e in exc.errors()[:5])
        return 422, f"the request is invalid ({places})"
    if isinstance(exc, InvalidRecording):
        return 422, f"the bundle is invalid ({len(exc.problems)} problem(s))"
    assert isinstance(exc, AppError)
    return exc.status, exc.detail or exc.title


def _path_uuid(request: Request, name: str) -> uuid.UUID | None:
    try:
        return uuid.UUID(str(request.path_params[name]))
    except (KeyError, ValueError):
        return None


def _caller(request: Request, db: Session) -> Principal | None:
    admitted = getattr(request.state, ADMITTED_PRINCIPAL, None)
    if isinstance(admitted, Principal):
        return admitted
    return bearer_principal(request, db)


def record_refusal(request: Request, exc: Exception) -> None:
    """Append the refusal of ``request`` by ``exc`` (see the module docstring)."""
    action = route_action(request)
    if action is None or getattr(request.state, REFUSAL_RECORDED, False):
        return
    status, reason = _status_and_reason(exc)
    if status >= 500:
        return
    with session_scope(request.app.state.sessionmaker) as db:
        record_event(db, request, _caller(request, db), action, Outcome.denied,
                     patient_id=_path_uuid(request, "patient_id"),
                     session_id=_path_uuid(request, "session_id"),
                     detail=f"{status}: {reason} ({request.method} {request.url.path})")


def _audited_handler(handler: Handler) -> Handler:
    async def handle(request: Request, exc: Exception) -> Response:
        await run_in_threadpool(record_refusal, request, exc)
        return await handler(request, exc)

    return handle


def install_refusal_audit(app: FastAPI) -> None:
    """Wrap the app's handlers of 4xx errors (installed before) so that each refusal of
    an audited route is recorded once."""
    for kind in (AppError, InvalidRecording, RequestValidationError):
        handler = app.exception_handlers[kind]
        app.add_exception_handler(kind, _audited_handler(handler))  # type: ignore[arg-type]
