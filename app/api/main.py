"""Gather every domain's router under ``/api/v1`` (prefix added by app.main)."""
from __future__ import annotations

import importlib

from fastapi import APIRouter

from app import health
from app.admin.endpoints import router as admin_router
from app.audit.endpoints import router as audit_router
from app.auth.endpoints import router as auth_router
from app.patients.endpoints import router as patients_router

api_router = APIRouter()
api_router.include_router(health.router)
api_router.include_router(auth_router)
api_router.include_router(admin_router)
api_router.include_router(audit_router)
api_router.include_router(patients_router)

#: Routers of domains built in parallel; included when their module exists.
_OPTIONAL_ROUTERS = ["app.ingest.endpoints", "app.pipeline.endpoints"]
for _name in _OPTIONAL_ROUTERS:
    try:
        _module = importlib.import_module(_name)
    except ModuleNotFoundError as exc:
        if exc.name is None or not _name.startswith(exc.name):
            raise
        continue
    api_router.include_router(_module.router)
