"""``GET /api/v1/fhir/Observation``: tremor measurements as a FHIR R4 ``searchset`` Bundle.

Clinicians read their own site, the patient named by the hospital id
(``subject.identifier``) and exact times; researchers read every site under the
research pseudonym and the shifted day (:mod:`app.research.pseudonym`). Audited
like every read of patient data.
"""
from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import urlencode

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse

from app.api.deps import SettingsDep, audited
from app.audit.service import AuditedAccess
from app.core.errors import PROBLEM_RESPONSES
from app.models import Role
from app.research import fhir, service
from app.research.endpoints import filters_detail, research_key
from app.research.repository import StoredRow
from app.research.schemas import CohortRow, FhirQuery

router = APIRouter(prefix="/fhir", tags=["fhir"], responses=PROBLEM_RESPONSES)

ObservationReader = Annotated[AuditedAccess, audited("fhir.observation", Role.clinician,
                                                     Role.researcher)]


def _facts(stored: StoredRow, row: CohortRow, identified: bool) -> fhir.ObservationFacts:
    if identified:
        ident = (fhir.observation_id(str(stored.session_id), stored.method),
                 fhir.hospital_id_system(str(stored.site_id)), stored.external_id,
                 stored.acquired_at.isoformat())
    else:
        ident = (f"{row.session_ref}-{row.method}", fhir.PSEUDONYM_SYSTEM, row.pseudonym,
                 row.acquired_on.isoformat())
    obs_id, system, value, effective = ident
    return fhir.ObservationFacts(
        id=obs_id, subject_system=system, subject_value=value, effective=effective,
        method=row.method, limb=row.limb, verdict=row.verdict,
        dominant_frequency_hz=row.dominant_frequency_hz, peak_to_peak_mm=row.peak_to_peak_mm)


def _page_url(request: Request, cursor: str | None) -> str:
    params: list[tuple[str, Any]] = [(k, v) for k, v in request.query_params.multi_items()
                                     if k != "_cursor"]
    if cursor is not None:
        params.append(("_cursor", cursor))
    query = urlencode(params)
    return str(request.url.replace(query=query))


@router.get("/Observation", responses={200: {"content": {fhir.MEDIA_TYPE: {}},
                                             "description": "a searchset Bundle"}})
def search_observations(request: Request, settings: SettingsDep, access: ObservationReader,
                        query: Annotated[FhirQuery, Query()]) -> JSONResponse:
    """One Observation per session × method of the current runs, ``_count`` per page."""
    principal = access.principal
    identified = principal.role is Role.clinician
    rows, next_cursor = service.page_rows(
        access.db, research_key(settings), query, limit=query.count, cursor=query.cursor,
        cursor_param="_cursor", sites=[principal.site_id] if identified else None,
        identified=identified)
    bundle = fhir.searchset(
        [fhir.observation(_facts(stored, row, identified)) for stored, row in rows],
        self_url=_page_url(request, query.cursor),
        next_url=_page_url(request, next_cursor) if next_cursor else None)
    access.allowed(detail=f"{filters_detail(query)} {len(rows)} observations")
    return JSONResponse(bundle, media_type=fhir.MEDIA_TYPE)
