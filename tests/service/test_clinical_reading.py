"""The clinical reading through the real API on real PostgreSQL (or the embedded SQLite):
headlines with the rating-scale estimate, "no tremor" and "not measurable" as results,
the change since the last comparable session, clinicians' ratings (versioned, audited,
exported, set against the instrument with a weighted kappa), the visit summary and its
FHIR DiagnosticReport.

The stored reports carry the clinical numbers the analysis will give
(``tests/dashboard/clinical_seed.py``).
"""
from __future__ import annotations

import csv
import io
import math
import uuid
from datetime import UTC, datetime

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from fhir.resources.R4B.diagnosticreport import DiagnosticReport
from sqlalchemy import select
from statsmodels.stats.inter_rater import cohens_kappa

from app.analysis.scales import ITEM_SCORES
from app.core.db import session_scope
from app.models import AuditEvent, Outcome, SessionRating
from tests.dashboard.clinical_seed import (
    NOT_MEASURABLE_ADVICE,
    seed_clinical_patient,
)


@pytest.fixture
def seeded(app: FastAPI, actors) -> tuple[uuid.UUID, dict[str, uuid.UUID]]:
    return seed_clinical_patient(app.state.sessionmaker, actors.site_a.id, actors.station.id,
                                 "MRN-R-1", datetime.now(UTC))


def _page(client: TestClient, actors, session_id: uuid.UUID) -> dict:
    r = client.get(f"/api/v1/dashboard/sessions/{session_id}", headers=actors.headers("clinician"))
    assert r.status_code == 200, r.text
    return r.json()


def _events(app: FastAPI, action: str) -> list[AuditEvent]:
    with session_scope(app.state.sessionmaker) as db:
        return list(db.scalars(select(AuditEvent).where(AuditEvent.action == action)
                               .order_by(AuditEvent.id)))


def test_headlines_results_and_change_since_the_last_comparable_session(
        client: TestClient, actors, seeded) -> None:
    _, ids = seeded
    tremor = _page(client, actors, ids["v3_right_postural"])
    h = tremor["report"]["headline"]
    assert h["verdict_words"] == "Tremor measured"
    assert h["sentence"] == ("Tremor measured: 5.2 Hz, 36.0 mm peak-to-peak "
                             "(95 % interval 31.0-41.5 mm)")
    # the largest window (44 mm, 38-51) is what the items score; the task picks them
    estimates = {e["item"]: e for e in h["estimates"]}
    assert list(estimates) == ["3.15", "4a"]
    assert estimates["3.15"]["text"] == ("MDS-UPDRS 3.15 (postural tremor of the hands): 3, "
                                         "estimate from the measurement")
    assert (estimates["4a"]["low"], estimates["4a"]["high"]) == (2.5, 3.0)
    assert "between 2.5 and 3" in estimates["4a"]["text"]
    # since visit 2 OFF (not the ON session in between): beyond noise; MDC of three
    change = tremor["change"]
    assert change["previous_session_id"] == str(ids["v2_right_postural"])
    assert change["ratio"] == pytest.approx(36.0 / 22.0)
    assert change["ratio_ci"][0] > 1.0 and change["beyond_noise"] is True
    assert "beyond measurement noise" in change["words"]
    assert change["mdc_n_sessions"] == 3
    d = [math.log(22 / 20), math.log(36 / 22)]
    assert change["mdc_factor"] == pytest.approx(math.exp(1.959964 * math.sqrt(
        (d[0] ** 2 + d[1] ** 2) / 2)), rel=1e-5)
    # on the second comparable session the ratio stands alone: the MDC is not yet known
    second = _page(client, actors, ids["v2_right_postural"])["change"]
    assert second["ratio"] == pytest.approx(22.0 / 20.0)
    assert second["mdc_factor"] is None and second["mdc_words"] is None

    none = _page(client, actors, ids["v3_left_postural"])
    h = none["report"]["headline"]
    assert h["sentence"] == ("No tremor detected: a tremor of 0.9 mm peak-to-peak or more "
                             "would have been seen")
    assert {e["item"]: (e["low"], e["high"]) for e in h["estimates"]} == {
        "3.15": (0, 0), "4a": (0, 0)}
    assert none["change"]["words"] == "No tremor detected, as at the last comparable session"
    poff = next(r for r in none["report"]["summary"] if r["method"] == "poff")
    assert poff["verdict_words"] == "No tremor detected" and "caution" not in poff["evidence_words"]

    nothing = _page(client, actors, ids["v3_right_kinetic"])
    h = nothing["report"]["headline"]
    assert h["sentence"] == ("Not measurable: no window could be measured: the wrist was "
                             "hidden in 6 of 6 windows.")
    assert h["advice"] == NOT_MEASURABLE_ADVICE and h["estimates"] == []
    assert nothing["change"] is None
    poff = next(r for r in nothing["report"]["summary"] if r["method"] == "poff")
    assert "limited evidence" not in poff["evidence_words"]

    rest = _page(client, actors, ids["v3_right_rest"])
    estimates = {e["item"]: e for e in rest["report"]["headline"]["estimates"]}
    assert list(estimates) == ["3.17", "3.18"]
    assert "between 1 and 2" in estimates["3.17"]["text"]  # 9.0-13.5 mm straddles 1 cm
    assert (estimates["3.18"]["low"], estimates["3.18"]["high"]) == (3, 3)  # 60 % of the time
    # visit 1's rest session has no interval: a ratio, said honestly without a flag
    assert rest["change"]["previous_session_id"] == str(ids["v1_right_rest"])
    assert rest["change"]["ratio"] == pytest.approx(11 / 9)
    assert rest["change"]["ratio_ci"] is None and rest["change"]["beyond_noise"] is None
    assert "no interval" in rest["change"]["words"]

    first = _page(client, actors, ids["v1_right_rest"])
    assert first["report"]["headline"]["interval_words"] == "no interval"
    assert first["change"] is None  # the first of its kind


def test_no_tremor_in_the_patient_list_the_table_and_the_trend(
        client: TestClient, actors, seeded) -> None:
    patient_id, ids = seeded
    h = actors.headers("clinician")
    rows = client.get("/api/v1/dashboard/patients", headers=h).json()["patients"]
    latest = {r["limb"]: r for r in next(p for p in rows if p["id"] == str(patient_id))["latest"]}
    assert latest["left_forearm"]["verdict_words"] == "No tremor detected"
    assert latest["left_forearm"]["detection_limit_mm"] == pytest.approx(0.9)
    assert latest["right_forearm"]["verdict"] == "not_measurable"  # the kinetic one, last
    page = client.get(f"/api/v1/dashboard/patients/{patient_id}", headers=h).json()
    by_id = {s["id"]: s for s in page["sessions"]}
    left = by_id[str(ids["v3_left_postural"])]
    assert left["verdict_words"] == "No tremor detected" and left["limited"] is False
    assert by_id[str(ids["v3_right_kinetic"])]["limited"] is False  # nothing to doubt
    assert by_id[str(ids["v3_right_postural"])]["poff_peak_to_peak_ci_mm"] == [31.0, 41.5]
    trends = client.get(f"/api/v1/figures/patients/{patient_id}/trends", headers=h).json()
    left_amp = next(limb for limb in trends["limbs"] if limb["limb"] == "left_forearm")["amplitude"]
    (none,) = [t for t in left_amp["data"] if t["meta"].get("role") == "no_tremor"]
    assert len(none["x"]) == 3
    # the bar reaches the detection limit from the no-tremor row
    tops = [y + up for y, up in zip(none["y"], none["error_y"]["array"], strict=True)]
    assert tops == pytest.approx([0.8, 0.7, 0.9])
    assert "no tremor" in left_amp["layout"]["yaxis"]["ticktext"]


def test_ratings_are_versioned_audited_and_checked(app: FastAPI, client: TestClient, actors,
                                                   seeded) -> None:
    _, ids = seeded
    h = actors.headers("clinician")
    base = f"/api/v1/dashboard/sessions/{ids['v3_right_postural']}/ratings"
    listed = client.get(base, headers=h).json()["ratings"]
    assert [(r["scale"], r["item"], r["score"]) for r in listed] == [
        ("MDS-UPDRS", "3.15", None), ("TETRAS", "4a", None)]
    assert listed[1]["allowed_scores"] == list(ITEM_SCORES["4a"])
    assert client.put(f"{base}/3.15", headers=h, json={"score": 2}).json()["version"] == 1
    changed = client.put(f"{base}/3.15", headers=h, json={"score": 3}).json()
    assert (changed["score"], changed["version"]) == (3, 2)
    assert client.put(f"{base}/4a", headers=h, json={"score": 2.5}).status_code == 200
    withdrawn = client.put(f"{base}/4a", headers=h, json={"score": None}).json()
    assert withdrawn["score"] is None and [v["score"] for v in withdrawn["versions"]] == [2.5, None]
    # an item the task does not rate, a score the item does not have: 422, audited as denied
    wrong_item = client.put(f"{base}/3.17", headers=h, json={"score": 1})
    assert wrong_item.status_code == 422 and "3.15, 4a" in wrong_item.json()["detail"]
    assert client.put(f"{base}/3.15", headers=h, json={"score": 2.5}).status_code == 422
    events = _events(app, "rating.set")
    assert [e.outcome for e in events] == [Outcome.allowed] * 4 + [Outcome.denied] * 2
    # a refusal names the session it concerned, as the allowed events do
    assert {str(e.session_id) for e in events} == {str(ids["v3_right_postural"])}
    assert "3.15, 4a" in events[4].detail
    listed = {r["item"]: r for r in client.get(base, headers=h).json()["ratings"]}
    assert listed["3.15"]["score"] == 3
    assert [v["score"] for v in listed["3.15"]["versions"]] == [2, 3]
    assert listed["3.15"]["author"] == "clinician@a.example"
    with session_scope(app.state.sessionmaker) as db:
        assert len(list(db.scalars(select(SessionRating)))) == 4  # nothing overwritten
    other = actors.headers("clinician_other_site")
    assert client.get(base, headers=other).status_code == 404
    assert client.put(f"{base}/3.15", headers=other, json={"score": 1}).status_code == 404


def _rate(client: TestClient, actors, ids: dict, scores: dict[str, tuple[str, float]]) -> None:
    for name, (item, score) in scores.items():
        r = client.put(f"/api/v1/dashboard/sessions/{ids[name]}/ratings/{item}",
                       headers=actors.headers("clinician"), json={"score": score})
        assert r.status_code == 200, r.text


#: Clinician scores of MDS-UPDRS 3.15 against the instrument's (its largest window's bin):
#: 26, 28, 12 and 44 mm score 2, 2, 2, 3; no tremor scores 0.
RATED_3_15 = {"v1_right_postural": 2, "v2_right_postural": 3, "v2_right_postural_on": 2,
              "v3_right_postural": 3, "v1_left_postural": 0, "v2_left_postural": 1,
              "v3_left_postural": 0}
INSTRUMENT_3_15 = {"v1_right_postural": 2, "v2_right_postural": 2, "v2_right_postural_on": 2,
                   "v3_right_postural": 3, "v1_left_postural": 0, "v2_left_postural": 0,
                   "v3_left_postural": 0}


def test_ratings_reach_the_research_rows_and_the_agreement(client: TestClient, actors,
                                                           seeded) -> None:
    _, ids = seeded
    _rate(client, actors, ids, {name: ("3.15", s) for name, s in RATED_3_15.items()})
    _rate(client, actors, ids, {"v3_right_rest": ("3.18", 2)})
    r = actors.headers("researcher")
    rows = client.get("/api/v1/research/sessions", headers=r,
                      params={"method": "poff", "limit": 1000}).json()["rows"]
    assert sorted(x["rating_updrs_3_15"] for x in rows if x["rating_updrs_3_15"] is not None) \
        == sorted(RATED_3_15.values())
    assert [x["rating_updrs_3_18"] for x in rows if x["rating_updrs_3_18"] is not None] == [2]
    got = client.get("/api/v1/research/sessions", headers=r,
                     params={"format": "csv", "method": "poff"})
    header = next(csv.reader(io.StringIO(got.text)))
    assert header[-7:] == ["rating_updrs_3_15", "rating_updrs_3_16", "rating_updrs_3_17",
                           "rating_updrs_3_18", "rating_tetras_4a", "rating_tetras_4b",
                           "rating_tetras_4c"]

    answer = client.get("/api/v1/research/agreement", headers=r,
                        params={"quantity": "rating", "item": "3.15", "method": "poff"})
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert (body["reference"], body["unit"], body["n"]) == ("rater", "score", 7)
    # every POFF row is counted: the 7 pairs, and the rest left out by reason (the task
    # does not rate 3.15 or nobody rated it; no estimate); no verdict table against a rater
    assert (body["n_used"], body["n_pairs_total"]) == (7, len(rows))
    assert body["n_dropped"]["reference_verdict"] == 0
    assert body["n_used"] + sum(body["n_dropped"].values()) == len(rows)
    assert body["detection"] is None
    pairs = sorted((p["method_value"], p["reference_value"]) for p in body["pairs"])
    assert pairs == sorted((INSTRUMENT_3_15[n], RATED_3_15[n]) for n in RATED_3_15)
    # the same kappa and interval as statsmodels on the same table
    cats = list(ITEM_SCORES["3.15"])
    table = np.zeros((5, 5))
    for a, b in pairs:
        table[cats.index(a), cats.index(b)] += 1
    expected = cohens_kappa(table, weights=np.array(cats), wt="quadratic")
    kappa = body["kappa"]
    assert (kappa["item"], kappa["weights"], kappa["n"]) == ("3.15", "quadratic", 7)
    assert kappa["kappa"] == pytest.approx(expected.kappa)
    assert kappa["kappa_ci"]["low"] == pytest.approx(expected.kappa_low)
    assert kappa["kappa_ci"]["high"] == pytest.approx(expected.kappa_upp)
    assert kappa["exact_agreement"] == pytest.approx(5 / 7)
    # the Bland-Altman numbers of the scores: instrument 2 points under the raters in total
    assert body["bias"] == pytest.approx(-2 / 7)
    for bad in ({"quantity": "rating"}, {"quantity": "frequency", "item": "3.15"},
                {"quantity": "rating", "item": "3.15", "reference": "accelerometer"}):
        assert client.get("/api/v1/research/agreement", headers=r, params=bad).status_code == 422
    accel = client.get("/api/v1/research/agreement", headers=r, params={"quantity": "frequency"})
    assert accel.json()["reference"] == "accelerometer" and accel.json()["kappa"] is None


def test_visit_summary_and_its_diagnostic_report(app: FastAPI, client: TestClient, actors,
                                                 seeded) -> None:
    patient_id, ids = seeded
    h = actors.headers("clinician")
    _rate(client, actors, ids, {"v3_right_postural": ("3.15", 3)})
    visit = client.get(f"/api/v1/dashboard/visits/{ids['v3_left_postural']}", headers=h).json()
    assert visit["patient_id"] == str(patient_id) and visit["external_id"] == "MRN-R-1"
    rows = [(r["headline"]["limb"], r["headline"]["task"]) for r in visit["rows"]]
    assert rows == [("right_forearm", "rest"), ("right_forearm", "postural"),
                    ("left_forearm", "postural"), ("right_forearm", "kinetic")]
    by_task = {(r["headline"]["limb"], r["headline"]["task"]): r for r in visit["rows"]}
    assert by_task[("right_forearm", "postural")]["ratings"] == {"3.15": 3}
    assert by_task[("right_forearm", "postural")]["change"]["beyond_noise"] is True
    (asym,) = visit["asymmetry"]
    assert asym["task"] == "postural" and asym["ratio"] is None
    assert asym["words"] == "Right only: no tremor detected on the other side (under 0.9 mm)"
    assert visit["previous_visit_start"] is not None
    # visit 2: right 22 mm and left no tremor OFF; ON only on the right
    second = client.get(f"/api/v1/dashboard/visits/{ids['v2_right_postural_on']}",
                        headers=h).json()
    assert len(second["rows"]) == 3 and second["anchor_session_id"] == str(
        ids["v2_right_postural_on"])

    got = client.get(f"/api/v1/dashboard/visits/{ids['v3_right_rest']}/fhir", headers=h)
    assert got.status_code == 200 and got.headers["content-type"].startswith(
        "application/fhir+json")
    report = DiagnosticReport.model_validate(got.json())
    assert report.status == "final" and report.code.coding[0].code == "26079004"
    assert report.subject.identifier.value == "MRN-R-1"
    references = [r.reference for r in report.result]
    assert references == [f"Observation/{ids[n]}-poff" for n in (
        "v3_right_rest", "v3_right_postural", "v3_left_postural", "v3_right_kinetic")]
    assert "No tremor detected: a tremor of 0.9 mm" in report.conclusion
    assert "estimate from the measurement" in report.conclusion
    # each reference names an Observation the FHIR search serves this clinician
    bundle = client.get("/api/v1/fhir/Observation", headers=h, params={"_count": 1000}).json()
    served = {f"Observation/{e['resource']['id']}" for e in bundle["entry"]}
    assert set(references) <= served
    assert [e.outcome for e in _events(app, "fhir.diagnostic_report")] == [Outcome.allowed]
    other = actors.headers("clinician_other_site")
    assert client.get(f"/api/v1/dashboard/visits/{ids['v3_right_rest']}/fhir",
                      headers=other).status_code == 404
