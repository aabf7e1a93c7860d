"""``GET /api/v1/health``: is the database reachable, is the broker reachable."""
from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy import text

router = APIRouter(tags=["health"])

State = Literal["ok", "unavailable", "in-process"]


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: State
    broker: State


def database_state(request: Request) -> State:
    try:
        with request.app.state.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except Exception:
        return "unavailable"
    return "ok"


def broker_state(broker_url: str | None, timeout_s: float = 1.0) -> State:
    """``in-process`` without a broker (embedded default), else whether Redis answers PING."""
    if broker_url is None:
        return "in-process"
    import redis

    try:
        client = redis.Redis.from_url(broker_url, socket_connect_timeout=timeout_s,
                                      socket_timeout=timeout_s)
        try:
            client.ping()
        finally:
            client.close()
    except Exception:
        return "unavailable"
    return "ok"


@router.get("/health", response_model=Health,
            responses={503: {"model": Health, "description": "a dependency is unavailable"}})
def health(request: Request) -> JSONResponse:
    """200 when the database and broker answer, 503 (same body) when one does not."""
    db = database_state(request)
    broker = broker_state(request.app.state.settings.broker_url)
    healthy = db == "ok" and broker != "unavailable"
    body = Health(status="ok" if healthy else "degraded", database=db, broker=broker)
    return JSONResponse(body.model_dump(), status_code=200 if healthy else 503)
