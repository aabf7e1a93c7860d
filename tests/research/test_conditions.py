"""Research rows carry the recording's conditions (task, medication, hours since the
dose, stimulation, distance, codec) in JSON, CSV and Parquet, filter by them, and name
every quantity as the patient history, the exports and FHIR do; agreement says which
pairs it used and compares the verdicts.

On SQLite and PostgreSQL (the service fixtures), over the :class:`Cohort` of conftest
plus one session with its conditions set.
"""
from __future__ import annotations

import csv
import io
from datetime import UTC, datetime, timedelta

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sqlalchemy import update

from app.core.db import session_scope
from app.models import RecordingSession
from app.models.analysis import AnalysisRun
from app.pipeline.history_csv import COLUMNS as HISTORY_COLUMNS
from app.research.export import ARROW_SCHEMA, COLUMNS
from app.research.fhir import observation
from app.research.schemas import RATING_COLUMNS, CohortRow
from tests.research.conftest import add_analysed_session, summary
from tests.service.support import add_patient

URL = "/api/v1/research/sessions"
AGREEMENT = "/api/v1/research/agreement"
CONDITIONS = ("task", "medication_state", "hours_since_dose_h", "stimulation",
              "wrist_depth_m", "video_codec")


@pytest.fixture
def conditioned(app, actors, cohort):
    """One more session: rest, levodopa OFF 12.5 h after the dose, DBS on, 2.6 m, h264."""
    acquired = datetime(2026, 11, 9, 9, 0, tzinfo=UTC)
    with session_scope(app.state.sessionmaker) as db:
        patient = add_patient(db, actors.site_a, "MRN-A-COND")
        analysed = add_analysed_session(
            db, patient, actors.station,
            [summary("poff", f_hz=4.0, p2p_mm=3.0), summary("accelerometer", f_hz=4.1,
                                                            p2p_mm=3.2)],
            acquired_at=acquired)
        db.execute(update(RecordingSession).where(RecordingSession.id == analysed.session_id)
                   .values(task="rest", medication_state="off", stimulation="on",
                           last_dose_at=acquired - timedelta(hours=12, minutes=30)))
        db.execute(update(AnalysisRun).where(AnalysisRun.id == analysed.run_id)
                   .values(wrist_depth_m=2.6, video_codec="h264"))
    return analysed


def _get(client, actors, url=URL, **params):
    response = client.get(url, params=params, headers=actors.headers("researcher"))
    assert response.status_code == 200, response.text
    return response


def test_rows_carry_their_conditions_in_json_csv_and_parquet(
        client, actors, conditioned) -> None:
    rows = _get(client, actors, task="rest", limit=1000).json()["rows"]
    assert {r["method"] for r in rows} == {"poff", "accelerometer"}
    row = next(r for r in rows if r["method"] == "poff")
    assert {c: row[c] for c in CONDITIONS} == {
        "task": "rest", "medication_state": "off", "hours_since_dose_h": 12.5,
        "stimulation": "on", "wrist_depth_m": 2.6, "video_codec": "h264"}
    assert row["reference_verdict"] == "tremor"

    text = _get(client, actors, task="rest", format="csv").text
    parsed = list(csv.DictReader(io.StringIO(text)))
    assert [r["hours_since_dose_h"] for r in parsed] == ["12.5", "12.5"]
    assert {r["video_codec"] for r in parsed} == {"h264"}
    table = pq.read_table(io.BytesIO(_get(client, actors, task="rest",
                                          format="parquet").content))
    assert table.column("stimulation").to_pylist() == ["on", "on"]
    assert table.column("wrist_depth_m").to_pylist() == [2.6, 2.6]

    # the other sessions: defaults of the manifest, nothing measured yet
    others = _get(client, actors, task="postural", limit=1000).json()["rows"]
    assert others and all(r["medication_state"] == "unknown" and r["hours_since_dose_h"] is None
                          and r["video_codec"] is None for r in others)


def test_conditions_and_iqrs_are_rounded_to_their_resolution(
        app, client, actors, conditioned) -> None:
    """Full-precision IQRs, dose interval and distance would single a row out: the
    research row gives 0.01 Hz, 0.1 mm, 0.1 h and 0.01 m."""
    from app.models.analysis import SessionSummary

    acquired = datetime(2026, 11, 9, 9, 0, tzinfo=UTC)
    with session_scope(app.state.sessionmaker) as db:
        db.execute(update(RecordingSession)
                   .where(RecordingSession.id == conditioned.session_id)
                   .values(last_dose_at=acquired - timedelta(hours=12, minutes=34)))
        db.execute(update(AnalysisRun).where(AnalysisRun.id == conditioned.run_id)
                   .values(wrist_depth_m=2.63719))
        db.execute(update(SessionSummary).where(SessionSummary.run_id == conditioned.run_id)
                   .values(frequency_iqr_hz=0.12345, peak_to_peak_iqr_mm=0.4567))
    rows = _get(client, actors, task="rest", limit=1000).json()["rows"]
    assert {(r["hours_since_dose_h"], r["wrist_depth_m"], r["frequency_iqr_hz"],
             r["peak_to_peak_iqr_mm"]) for r in rows} == {(12.6, 2.64, 0.12, 0.5)}


@pytest.mark.parametrize(("params", "expected"), [
    ({"stimulation": "on"}, 2), ({"video_codec": "h264"}, 2), ({"medication_state": "off"}, 2),
    ({"task": "rest", "stimulation": "off"}, 0),
])
def test_filters_by_condition(client, actors, conditioned, params, expected) -> None:
    assert len(_get(client, actors, limit=1000, **params).json()["rows"]) == expected


def test_one_name_per_quantity_across_history_research_csv_parquet_and_fhir() -> None:
    research = tuple(CohortRow.model_fields)
    assert COLUMNS == research == tuple(ARROW_SCHEMA.names)  # CSV, JSON, Parquet
    # every history column a researcher may see is a research column of the same name
    # (the history's session id and true time are the clinicians')
    shared = set(HISTORY_COLUMNS) - {"session_id", "acquired_at"}
    assert shared <= set(research), shared - set(research)
    assert not {"usable_windows", "windows", "acquired_date"} & set(research)
    # FHIR's components are coded by the same names
    from app.research.fhir import ObservationFacts

    obs = observation(ObservationFacts(
        id="x", subject_system="s", subject_value="v", effective="2026-01-01",
        method="poff", limb="right_forearm", verdict="tremor", dominant_frequency_hz=5.0,
        peak_to_peak_mm=4.0))
    codes = {c["code"]["coding"][0]["code"] for c in obs["component"]}
    assert codes == {"dominant_frequency_hz", "peak_to_peak_mm"} and codes <= shared
    # the clinician's ratings: one column per item, the last ones, typed the same in
    # every format, and no other name for a rating in the history or in FHIR
    ratings = tuple(RATING_COLUMNS.values())
    assert len(set(ratings)) == len(RATING_COLUMNS) == 7
    assert research[-len(ratings):] == ratings
    assert all(ARROW_SCHEMA.field(name).type == pa.float64() for name in ratings)
    assert all(CohortRow.model_fields[name].annotation == float | None for name in ratings)
    elsewhere = set(HISTORY_COLUMNS) | codes
    assert not {c for c in elsewhere if c.startswith("rating") or "updrs" in c
                or "tetras" in c} - set(ratings)


def test_agreement_says_what_it_used_and_dropped(client, actors, cohort) -> None:
    poff = _get(client, actors, AGREEMENT, method="poff").json()
    # S1..S6 current POFF rows: S6 POFF no_tremor, S5 reference no_tremor
    assert (poff["n_pairs_total"], poff["n_used"], poff["n"]) == (6, 4, 4)
    assert poff["n_dropped"] == {"method_verdict": 1, "reference_verdict": 1, "missing": 0}
    assert poff["include_non_tremor"] is False

    kinect = _get(client, actors, AGREEMENT, method="kinect", quantity="peak_to_peak").json()
    assert (kinect["n_pairs_total"], kinect["n_used"]) == (4, 2)
    assert kinect["n_dropped"] == {"method_verdict": 2, "reference_verdict": 0, "missing": 0}
    # its miss (S2: no tremor where the accelerometer measured 5.0 mm) counted as 0 mm
    both = _get(client, actors, AGREEMENT, method="kinect", quantity="peak_to_peak",
                include_non_tremor="true").json()
    assert both["n_used"] == 3 and both["n_dropped"]["method_verdict"] == 1  # S3 unmeasurable
    assert sorted((p["method_value"], p["reference_value"]) for p in both["pairs"]) == [
        (0.0, 5.0), (1.2, 1.5), (3.0, 4.5)]
    assert both["mae"] > kinect["mae"]
    # a miss has no frequency: include_non_tremor leaves the frequency pairs as they were
    freq = _get(client, actors, AGREEMENT, method="kinect", include_non_tremor="true").json()
    assert freq["n_used"] == 2


def test_agreement_detection_table_with_wilson_intervals(client, actors, cohort) -> None:
    from statsmodels.stats.proportion import proportion_confint

    det = _get(client, actors, AGREEMENT, method="poff").json()["detection"]
    # S1-S4 both tremor; S5 POFF tremor, reference none; S6 POFF none, reference tremor
    assert (det["true_positive"], det["false_negative"], det["false_positive"],
            det["true_negative"], det["n"], det["n_not_measurable"]) == (4, 1, 1, 0, 6, 0)
    assert det["sensitivity"] == pytest.approx(0.8) and det["specificity"] == 0.0
    low, high = proportion_confint(4, 5, alpha=0.05, method="wilson")
    assert (det["sensitivity_ci"]["low"], det["sensitivity_ci"]["high"]) == (
        pytest.approx(low), pytest.approx(high))
    low, high = proportion_confint(0, 1, alpha=0.05, method="wilson")
    assert det["specificity_ci"]["low"] == pytest.approx(0.0, abs=1e-12)
    assert det["specificity_ci"]["high"] == pytest.approx(high)

    kinect = _get(client, actors, AGREEMENT, method="kinect").json()["detection"]
    assert (kinect["true_positive"], kinect["false_negative"], kinect["n_not_measurable"]) == (
        2, 1, 1)  # S3's not_measurable is left out and counted
    assert kinect["specificity"] is None and kinect["specificity_ci"] is None
