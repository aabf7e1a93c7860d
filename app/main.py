"""Build the FastAPI application (nothing else happens here).

``uvicorn --factory app.main:create_app`` or ``tremor serve``. The settings, the
engine and the session factory live on ``app.state`` so that tests and the
embedded default can build an app for any database without globals.
"""
from __future__ import annotations

import sys
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager

from fastapi import FastAPI

from app.api.allow_header import install_allow_header
from app.api.main import api_router, page_router
from app.api.refusals import install_refusal_audit
from app.core.config import PublicSecret, Settings, get_settings, refuse_public_secrets
from app.core.db import make_engine, make_sessionmaker
from app.core.errors import install_error_handlers
from app.core.headers import ApiSecurityHeaders


def create_app(settings: Settings | None = None, *,
               on_shutdown: Sequence[Callable[[], None]] = ()) -> FastAPI:
    """The application on ``settings``; ``on_shutdown`` runs when the server stops
    (before the engine is disposed), e.g. the in-process executor's shutdown.

    Refuses settings on a public development secret (:class:`PublicSecret`); built
    from the environment (``uvicorn --factory``) it then exits with that one line.
    """
    if settings is None:
        settings = get_settings()
        try:
            refuse_public_secrets(settings)
        except PublicSecret as exc:
            print(f"tremor: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
    refuse_public_secrets(settings)
    engine = make_engine(settings.database_url)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        yield
        for hook in on_shutdown:
            hook()
        engine.dispose()

    app = FastAPI(
        title="Tremor measurement service",
        summary="Contactless tremor measurement (POFF) for Parkinson's clinics",
        version="0.1.0",
        openapi_url="/api/v1/openapi.json",
        docs_url=None,  # Swagger UI is served offline at /docs (app.api.docs)
        redoc_url=None,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = make_sessionmaker(engine)
    install_error_handlers(app)
    install_refusal_audit(app)
    install_allow_header(app)
    app.add_middleware(ApiSecurityHeaders)
    app.include_router(api_router, prefix="/api/v1")
    app.include_router(page_router)  # the API docs page, the dashboard's pages and /static
    return app
