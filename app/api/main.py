"""Every route of the service: each domain's API router under ``/api/v1`` (``api_router``,
prefix added by app.main) and the pages with their static files (``page_router``)."""
from __future__ import annotations

from fastapi import APIRouter

from app import health
from app.admin.endpoints import router as admin_router
from app.api.docs import router as docs_router
from app.audit.endpoints import router as audit_router
from app.auth.endpoints import router as auth_router
from app.auth.station_endpoints import router as stations_router
from app.dashboard.endpoints import router as dashboard_router
from app.dashboard.figure_endpoints import router as figures_router
from app.dashboard.pages import router as dashboard_pages_router
from app.ingest.endpoints import router as ingest_router
from app.patients.endpoints import router as patients_router
from app.pipeline.endpoints import router as pipeline_router
from app.research.endpoints import router as research_router
from app.research.fhir_endpoints import router as fhir_router
from app.sessions.endpoints import router as sessions_router

api_router = APIRouter()
api_router.include_router(health.router)
api_router.include_router(auth_router)
api_router.include_router(stations_router)
api_router.include_router(admin_router)
api_router.include_router(audit_router)
api_router.include_router(patients_router)
api_router.include_router(ingest_router)
api_router.include_router(sessions_router)
api_router.include_router(pipeline_router)
api_router.include_router(research_router)
api_router.include_router(fhir_router)
api_router.include_router(dashboard_router)
api_router.include_router(figures_router)

page_router = APIRouter()
page_router.include_router(docs_router)  # before the dashboard's /static/{path}
page_router.include_router(dashboard_pages_router)
