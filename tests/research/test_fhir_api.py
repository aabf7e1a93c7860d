"""GET /api/v1/fhir/Observation, every resource parsed by an independent FHIR model library.

``fhir.resources`` ships the R4B models; R4B changed no element of Observation or
Bundle against R4, so an R4 resource that R4B's models reject is invalid R4 too.
"""
from __future__ import annotations

from datetime import date, datetime
from urllib.parse import parse_qs, urlparse

import pytest
from fhir.resources.R4B.bundle import Bundle
from fhir.resources.R4B.observation import Observation

from app.research.pseudonym import patient_pseudonym
from tests.service.support import TEST_RESEARCH_KEY

URL = "/api/v1/fhir/Observation"
KEY = TEST_RESEARCH_KEY.encode()


def _bundle(client, actors, who, **params) -> tuple[Bundle, list[Observation], dict]:
    response = client.get(URL, params=params, headers=actors.headers(who))
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("application/fhir+json")
    raw = response.json()
    bundle = Bundle.model_validate(raw)
    observations = [Observation.model_validate(e["resource"]) for e in raw["entry"]]
    return bundle, observations, raw


def _component(obs: Observation, code: str):
    return next(c for c in obs.component if c.code.coding[0].code == code)


def test_researcher_bundle_is_valid_and_pseudonymised(client, actors, cohort) -> None:
    bundle, observations, raw = _bundle(client, actors, "researcher", _count=1000)
    assert bundle.type == "searchset" and len(observations) == 16
    pseudonyms = {patient_pseudonym(KEY, p.id) for p in cohort.patients}
    for obs in observations:
        assert obs.status == "final"
        assert (obs.code.coding[0].system, obs.code.coding[0].code) == (
            "http://snomed.info/sct", "26079004")
        assert obs.subject.identifier.system == "urn:tremor:research-pseudonym"
        assert obs.subject.identifier.value in pseudonyms
        assert type(obs.effectiveDateTime) is date  # a day, no time
        assert obs.method.text in {"POFF (Pose and Optical Flow Fusion)", "Kinect skeleton",
                                   "Wrist accelerometer"}
        assert obs.device.display
    tremor = [o for o in observations if o.interpretation[0].coding[0].code == "tremor"]
    for obs in tremor:
        f, p2p = _component(obs, "dominant_frequency_hz"), _component(obs, "peak_to_peak_mm")
        assert (f.valueQuantity.system, f.valueQuantity.code) == ("http://unitsofmeasure.org", "Hz")
        assert (p2p.valueQuantity.code, p2p.valueQuantity.unit) == ("mm", "mm")
    absent = [o for o in observations if o.interpretation[0].coding[0].code == "no_tremor"]
    assert absent and all(_component(o, "dominant_frequency_hz").dataAbsentReason.coding[0].code
                          == "not-applicable" for o in absent)
    assert "MRN-" not in str(raw)


def test_clinician_reads_own_site_by_hospital_id_with_times(client, actors, cohort) -> None:
    _, observations, _ = _bundle(client, actors, "clinician")
    assert len(observations) == 6  # site A: S1 and S2, three methods each
    assert {o.subject.identifier.value for o in observations} == {"MRN-A-0001"}
    assert all(isinstance(o.effectiveDateTime, datetime) and o.effectiveDateTime.minute == 17
               for o in observations)
    _, other, _ = _bundle(client, actors, "clinician_other_site")
    assert {o.subject.identifier.value for o in other} == {"MRN-B-0001", "MRN-B-0002"}


def test_paging_by_next_link_and_filters(client, actors, cohort) -> None:
    bundle, observations, raw = _bundle(client, actors, "researcher", _count=5, method="poff")
    seen = [o.id for o in observations]
    while (link := next((lk for lk in raw["link"] if lk["relation"] == "next"), None)):
        params = {k: v[0] for k, v in parse_qs(urlparse(link["url"]).query).items()}
        assert params["method"] == "poff" and params["_count"] == "5"
        _, observations, raw = _bundle(client, actors, "researcher", **params)
        seen += [o.id for o in observations]
    assert len(seen) == len(set(seen)) == 6
    assert all(i.endswith("-poff") for i in seen)


@pytest.mark.parametrize("params", [{"_count": 0}, {"patient": "x"}, {"_cursor": "bad"},
                                    {"limb": "leg"}])
def test_bad_search_parameters_are_422(client, actors, cohort, params) -> None:
    response = client.get(URL, params=params, headers=actors.headers("researcher"))
    assert response.status_code == 422


def test_roles(client, actors, cohort) -> None:
    for who, status in [("admin", 403), ("station", 403), ("none", 401)]:
        assert client.get(URL, headers=actors.headers(who)).status_code == status
