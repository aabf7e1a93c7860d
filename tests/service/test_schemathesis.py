"""Schemathesis (bounded) against the OpenAPI document: every generated request gets an
answer the document declares (status, headers, content type, body schema), and none
is a 500.

Every default check runs except ``positive_data_acceptance``: the document cannot say
everything a request must satisfy (a date between 1990 and tomorrow, a site that
exists, a hop no longer than its window), so a schema-valid request may rightly be
refused with a declared 4xx.

Each operation is called as a principal that may use it (the owner for administration,
a station for uploads, a clinician otherwise) with a fresh token, over the
:func:`~tests.service.fixtures.patient_data` rows, on PostgreSQL (the production
database; about 20 s on an idle 2-core machine, hence ``slow``). The ``Allow`` of every
405 and the statuses that bounded generation rarely reaches are checked in
``tests/service/test_security.py`` (section 11).
"""
from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from tests.service.support import Actors

#: Examples generated per operation: bounded so the whole run stays under a minute.
MAX_EXAMPLES = 12

def _caller(path: str, method: str) -> str:
    if path.startswith(("/api/v1/admin", "/api/v1/audit")):
        return "owner"
    if path.startswith("/api/v1/uploads") or (path == "/api/v1/sessions" and method == "POST"):
        return "station"
    return "clinician"


@pytest.mark.slow
@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)
def test_api_conforms_to_its_openapi_document(app, actors: Actors, patient_data) -> None:
    schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", app)
    failures: list[str] = []
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) > 20

    for operation in operations:
        @given(case=operation.as_strategy())
        @settings(max_examples=MAX_EXAMPLES, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        def call(case) -> None:
            who = _caller(case.path, case.method)
            headers = actors.headers(who) if who == "station" else {
                "Authorization": f"Bearer {actors.token(who)}"}
            case.call_and_validate(headers=headers, excluded_checks=[positive_data_acceptance])

        try:
            call()
        except (Exception, BaseExceptionGroup) as exc:  # noqa: BLE001 - all reported below
            failures.append(f"{operation.label}: {exc}")
    assert not failures, "\n\n".join(failures)
