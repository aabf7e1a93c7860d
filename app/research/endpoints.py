"""Research routes: ``GET /research/sessions`` (JSON pages, CSV or Parquet exports) and
``GET /research/agreement``; the FHIR route is in :mod:`app.research.fhir_endpoints`.

Researchers only, every site, pseudonymised (:mod:`app.research.service`). Every call
of patient data is audited through :func:`app.api.deps.audited` (allowed or refused);
an export is audited when it starts, with its filters.
"""
from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import StreamingResponse

from app.api.deps import Principal, SettingsDep, allow, audited
from app.audit.service import AuditedAccess
from app.core.config import Settings
from app.core.db import session_scope
from app.core.errors import PROBLEM_RESPONSES, ErrorItem, UnprocessableContent
from app.models import Role
from app.research import service
from app.research.export import (
    CSV_MEDIA_TYPE,
    PARQUET_MEDIA_TYPE,
    csv_chunks,
    parquet_chunks,
)
from app.research.schemas import (
    AgreementOut,
    AgreementQuery,
    CohortFilters,
    CohortPage,
    CohortQuery,
    Format,
    MethodInfo,
    method_list,
)

router = APIRouter(prefix="/research", tags=["research"], responses=PROBLEM_RESPONSES)

CohortReader = Annotated[AuditedAccess, audited("research.sessions", Role.researcher)]
AgreementReader = Annotated[AuditedAccess, audited("research.agreement", Role.researcher)]
MethodsReader = Annotated[Principal, Depends(allow(Role.researcher))]

_ACCEPTED = {"text/csv": "csv", PARQUET_MEDIA_TYPE: "parquet", "application/json": "json"}
_EXPORTS = {"csv": (CSV_MEDIA_TYPE, csv_chunks, "cohort.csv"),
            "parquet": (PARQUET_MEDIA_TYPE, parquet_chunks, "cohort.parquet")}


def research_key(settings: Settings) -> bytes:
    return settings.research_key.get_secret_value().encode("utf-8")


def negotiated_format(query_format: Format | None, accept: str | None) -> Format:
    """``format=`` if given, else the first of the Accept header's types we serve, else json."""
    if query_format is not None:
        return query_format
    for part in (accept or "").split(","):
        media = part.split(";", 1)[0].strip().lower()
        if media in _ACCEPTED:
            return _ACCEPTED[media]  # type: ignore[return-value]
    return "json"


def filters_detail(query: CohortFilters) -> str:
    """The query in the audit log (filters only: none of them identifies anyone)."""
    values = query.model_dump(exclude_none=True, exclude={"cursor"}, mode="json")
    return " ".join(f"{k}={v}" for k, v in values.items()) or "no filters"


def _stream(request: Request, key: bytes, query: CohortQuery, fmt: str) -> Iterator[bytes]:
    # The request's session ends before the body is sent: the export reads in its own.
    _, write, _ = _EXPORTS[fmt]
    with session_scope(request.app.state.sessionmaker) as db:
        yield from write(service.cohort_rows(db, key, query))


@router.get("/sessions", response_model=CohortPage,
            responses={200: {"content": {CSV_MEDIA_TYPE: {}, PARQUET_MEDIA_TYPE: {}},
                             "description": "a page (JSON) or the whole cohort (CSV, Parquet)"}})
def cohort(request: Request, settings: SettingsDep, access: CohortReader,
           query: Annotated[CohortQuery, Query()]):
    """One row per session × method (current analysis runs), pseudonymised.

    ``format=json`` pages (``limit``, ``cursor``); ``csv`` and ``parquet`` stream the
    whole filtered cohort (pagination is JSON only).
    """
    fmt = negotiated_format(query.format, request.headers.get("accept"))
    key = research_key(settings)
    if fmt != "json" and (query.limit is not None or query.cursor is not None):
        raise UnprocessableContent(
            f"format={fmt} exports the whole cohort; limit and cursor page format=json only",
            errors=[ErrorItem(path="query.limit" if query.limit else "query.cursor",
                              message="only with format=json")])
    if fmt == "json":
        page = service.cohort_page(access.db, key, query, limit=query.limit,
                                   cursor=query.cursor)
        access.allowed(detail=f"format={fmt} {filters_detail(query)}")
        return page
    access.allowed(detail=f"format={fmt} {filters_detail(query)}")
    media_type, _, filename = _EXPORTS[fmt]
    return StreamingResponse(_stream(request, key, query, fmt), media_type=media_type,
                             headers={"Content-Disposition": f'attachment; filename="{filename}"'})


@router.get("/methods", response_model=list[MethodInfo])
def methods(principal: MethodsReader) -> list[MethodInfo]:
    """The measurement methods rows and agreements name, in listing order, with their
    words (no patient data: not audited)."""
    return method_list()


@router.get("/agreement", response_model=AgreementOut)
def method_agreement(settings: SettingsDep, access: AgreementReader,
                     query: Annotated[AgreementQuery, Query()]) -> AgreementOut:
    """Bland-Altman agreement of ``method`` with the reference method on ``quantity``, over
    the rows of that method whose verdict is ``tremor`` (``include_non_tremor``: also its
    misses, as 0 mm) and whose reference measured a tremor. ``n_pairs_total``,
    ``n_used`` and ``n_dropped`` (by reason) say what was used; ``detection`` compares
    the two verdicts (sensitivity and specificity with Wilson intervals)."""
    result = service.method_agreement(access.db, research_key(settings), query)
    access.allowed(detail=f"{filters_detail(query)} n={result.n}")
    return result
