"""The API's interactive documentation (Swagger UI), served offline.

Swagger UI's files come from the installed ``fastapi-offline`` package (the same files
FastAPI would fetch from a CDN), the page is static HTML from ``frontend/`` and its
start-up script is a file of this origin: the pages' Content-Security-Policy
(``script-src 'self'``) allows all of it, and nothing leaves the clinic network.
``/docs`` is the page; ``/api/v1/docs`` leads there.
"""
from __future__ import annotations

from pathlib import Path

import fastapi_offline
from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, RedirectResponse, Response

from app.core.errors import NotFound
from app.dashboard.pages import html_page

#: Swagger UI's script, style sheet and icon as installed.
SWAGGER_UI_DIR = Path(fastapi_offline.__file__).resolve().parent / "static"
SWAGGER_UI_FILES = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
                    "favicon.png": "image/png"}

router = APIRouter(include_in_schema=False)


@router.get("/docs")
def swagger_ui(request: Request) -> Response:
    return html_page(request, "docs.html")


@router.get("/api/v1/docs")
def old_docs_path() -> RedirectResponse:
    return RedirectResponse("/docs", status_code=308)


@router.get("/static/vendor/swagger-ui/{name}")
def swagger_ui_file(name: str) -> FileResponse:
    if name not in SWAGGER_UI_FILES:
        raise NotFound(f"no Swagger UI file {name!r}")
    return FileResponse(SWAGGER_UI_DIR / name, media_type=SWAGGER_UI_FILES[name],
                        headers={"Cache-Control": "public, max-age=86400",
                                 "X-Content-Type-Options": "nosniff"})
