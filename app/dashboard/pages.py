"""The dashboard's pages and static files (no patient data, no credentials needed).

Pages (``/``, ``/patients``, ``/patients/{id}``, ``/sessions/{id}``, ...) are static HTML
from ``frontend/`` (``no-cache`` with an entity tag) naming their scripts and style
sheets by content-versioned URLs that are cached as immutable
(:mod:`app.dashboard.assets`); their data comes from the JSON endpoints
(:mod:`app.dashboard.endpoints`, :mod:`app.dashboard.figure_endpoints`) with the bearer
token the login page keeps in ``sessionStorage``. ``/static/vendor/`` holds plotly.js's
"basic" partial bundle (scatter traces are all the figures use; fetched from npm by
``scripts/vendor-plotly-basic`` at the version the Python ``plotly`` package ships):
its file name carries its version, so it is served gzip-compressed and cached as
immutable. Nothing is fetched from a CDN, and the pages' Content-Security-Policy
allows this origin only. :mod:`app.api.main` serves these routes (``page_router``).
"""
from __future__ import annotations

import gzip
import uuid
from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter, Request, status
from fastapi.responses import FileResponse, Response

from app.core.errors import NotFound
from app.dashboard.assets import assets_of
from app.dashboard.conditional import etag_matches

#: The dashboard's static files (pages, scripts, styles).
FRONTEND_DIR = Path(__file__).resolve().parents[2] / "frontend"
#: Third-party files whose names carry their version (``plotly-basic-4.1.1.min.js``).
VENDOR_DIR = FRONTEND_DIR / "vendor"
#: A versioned file never changes under its name: browsers keep it a year, unasked.
IMMUTABLE = "public, max-age=31536000, immutable"

#: Pages may load scripts, styles, images and data from this origin only. Plotly
#: injects its own <style> elements and draws into data:/blob: images.
CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self'; "
    "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
#: Headers of every HTML page of the service.
PAGE_HEADERS = {
    "Content-Security-Policy": CONTENT_SECURITY_POLICY,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}
_STATIC_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html",
                 ".svg": "image/svg+xml", ".png": "image/png", ".ico": "image/x-icon"}

router = APIRouter(include_in_schema=False)


def html_page(request: Request, name: str) -> Response:
    """A page of ``frontend/`` naming the versioned scripts and styles (:mod:`assets`):
    ``no-cache`` with an entity tag, so a reload costs a 304 when the page is unchanged."""
    page = assets_of(FRONTEND_DIR).page(name)
    headers = {**PAGE_HEADERS, "ETag": page.etag}
    if etag_matches(request, page.etag):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
    return Response(page.body, media_type="text/html", headers=headers)


@router.get("/")
def login_page(request: Request) -> Response:
    return html_page(request, "login.html")


@router.get("/patients")
def patients_page(request: Request) -> Response:
    return html_page(request, "patients.html")


@router.get("/patients/{patient_id}")
def patient_page(request: Request, patient_id: uuid.UUID) -> Response:
    return html_page(request, "patient.html")


@router.get("/sessions/{session_id}")
def session_page(request: Request, session_id: uuid.UUID) -> Response:
    return html_page(request, "session.html")


@router.get("/visits/{session_id}")
def visit_page(request: Request, session_id: uuid.UUID) -> Response:
    """The summary of the visit a session belongs to (data from ``/api/v1/dashboard/visits``)."""
    return html_page(request, "visit.html")


@router.get("/research")
def research_page(request: Request) -> Response:
    """The researchers' cohort page (data from ``/api/v1/research``)."""
    return html_page(request, "research.html")


@router.get("/compare")
def compare_page(request: Request) -> Response:
    return html_page(request, "compare.html")


@lru_cache(maxsize=8)
def _gzipped(path: Path) -> bytes:
    return gzip.compress(path.read_bytes(), compresslevel=9, mtime=0)


@router.get("/static/vendor/{name}")
def vendor_file(request: Request, name: str) -> Response:
    """A versioned third-party script: gzip when the browser takes it, immutable caching."""
    target = VENDOR_DIR / name
    if "/" in name or not name.endswith(".js") or not target.is_file():
        raise NotFound(f"no vendor file {name!r}")
    headers = {"Cache-Control": IMMUTABLE, "X-Content-Type-Options": "nosniff",
               "Vary": "Accept-Encoding"}
    if "gzip" in request.headers.get("accept-encoding", ""):
        return Response(_gzipped(target), media_type="text/javascript",
                        headers={**headers, "Content-Encoding": "gzip"})
    return FileResponse(target, media_type="text/javascript", headers=headers)


@router.get("/static/{path:path}")
def static_file(request: Request, path: str) -> Response:
    """A file under ``frontend/``; nothing outside it (no ``..``, no absolute paths).

    A versioned name (``js/api.<hash>.js``, :mod:`app.dashboard.assets`) is immutable and
    gzip-compressed when the browser takes it; a plain name is ``no-cache``.
    """
    asset = assets_of(FRONTEND_DIR).files.get(path)
    if asset is not None:
        headers = {"Cache-Control": IMMUTABLE, "X-Content-Type-Options": "nosniff",
                   "Vary": "Accept-Encoding"}
        if "gzip" in request.headers.get("accept-encoding", ""):
            return Response(asset.gzipped, media_type=asset.media_type,
                            headers={**headers, "Content-Encoding": "gzip"})
        return Response(asset.body, media_type=asset.media_type, headers=headers)
    root = FRONTEND_DIR.resolve()
    if "\x00" in path:  # not a file name on any system (and resolve() would raise)
        raise NotFound(f"no static file {path!r}")
    target = (root / path).resolve()
    if (not target.is_relative_to(root) or not target.is_file()
            or target.suffix not in _STATIC_TYPES):
        raise NotFound(f"no static file {path!r}")
    return FileResponse(target, media_type=_STATIC_TYPES[target.suffix],
                        headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"})
