"""GET /api/v1/research/sessions: rows, filters, bad filters, pages, CSV and Parquet, audit.

On SQLite and PostgreSQL (the service fixtures), over the :class:`Cohort` of conftest.
"""
from __future__ import annotations

import csv
import io
import uuid

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sqlalchemy import select

from app.core.db import session_scope
from app.models import AuditEvent, Outcome
from app.research.pseudonym import patient_pseudonym, site_code
from tests.service.support import TEST_RESEARCH_KEY

URL = "/api/v1/research/sessions"
KEY = TEST_RESEARCH_KEY.encode()


def _get(client, actors, params=None, **kwargs):
    return client.get(URL, params=params, headers={**actors.headers("researcher"),
                                                   **kwargs.pop("headers", {})}, **kwargs)


def _rows(client, actors, **params):
    response = _get(client, actors, {**params, "limit": 1000})
    assert response.status_code == 200, response.text
    return response.json()["rows"]


def test_one_row_per_session_and_method_of_current_runs(client, actors, cohort) -> None:
    rows = _rows(client, actors)
    assert len(rows) == 3 + 3 + 3 + 3 + 2 + 2  # the first run of S1 is not current
    p1 = patient_pseudonym(KEY, cohort.patients[0].id)
    s1 = [r for r in rows if r["pseudonym"] == p1 and r["method"] == "poff"]
    # rows come in an order unrelated to acquisition (docs/research.md), so sorted here
    assert sorted(r["dominant_frequency_hz"] for r in s1) == [5.0, 5.5]
    first = min(s1, key=lambda r: r["dominant_frequency_hz"])
    assert first["site_code"] == site_code(KEY, actors.site_a.id)
    assert (first["reference_frequency_hz"], first["reference_peak_to_peak_mm"]) == (4.8, 4.5)
    assert first["algorithm_version"] == "poff-test-1"
    assert (first["n_windows"], first["n_windows_total"], first["usable_s"]) == (4, 5, 10.0)
    assert first["detection_limit_mm"] == 0.2 and first["limited"] is False
    # the reference is the accelerometer's where its verdict is tremor; never on its own row
    accel = [r for r in rows if r["method"] == "accelerometer"]
    assert all(r["reference_frequency_hz"] is None for r in accel)
    s5 = [r for r in rows if r["pseudonym"] == patient_pseudonym(KEY, cohort.patients[2].id)
          and r["method"] == "poff"]
    # S5: the accelerometer saw no tremor (no reference); S6: POFF saw none, the reference stays
    assert sorted(((r["verdict"], r["reference_frequency_hz"]) for r in s5), reverse=True) == [
        ("tremor", None), ("no_tremor", 5.0)]
    no_tremor = [r for r in rows if r["verdict"] == "no_tremor"]
    assert no_tremor and all(r["dominant_frequency_hz"] is None for r in no_tremor)


def test_intervals_between_a_patients_sessions_are_kept(client, actors, cohort) -> None:
    p1 = patient_pseudonym(KEY, cohort.patients[0].id)
    days = sorted({r["acquired_on"] for r in _rows(client, actors, method="poff")
                   if r["pseudonym"] == p1})
    from datetime import date

    first, second = (date.fromisoformat(d) for d in days)
    assert (second - first).days == 14  # 1 Nov 10:17 and 15 Nov 23:17, shifted alike


@pytest.mark.parametrize(("params", "expected"), [
    ({"method": "kinect"}, 4),
    ({"verdict": "no_tremor"}, 3),
    ({"verdict": "not_measurable"}, 1),
    ({"limb": "left_forearm"}, 3),
    ({"algorithm_version": "poff-test-2"}, 2),
    ({"algorithm_version": "poff-old"}, 0),  # only a superseded run had it
    ({"min_usable_s": 8}, 15),
    ({"method": "poff", "verdict": "tremor", "limb": "right_forearm"}, 4),
])
def test_filters(client, actors, cohort, params, expected) -> None:
    rows = _rows(client, actors, **params)
    assert len(rows) == expected
    for name, value in params.items():
        if name in ("method", "verdict", "limb", "algorithm_version"):
            assert {r[name] for r in rows} <= {value}


def test_site_filter_by_code(client, actors, cohort) -> None:
    code_b = site_code(KEY, actors.site_b.id)
    rows = _rows(client, actors, site=code_b)
    assert len(rows) == 10 and {r["site_code"] for r in rows} == {code_b}
    unused = next(c for c in ("S-AAAA", "S-BBBB", "S-CCCC")
                  if c not in {site_code(KEY, s.id) for s in (actors.site_a, actors.site_b)})
    assert _rows(client, actors, site=unused) == []


def test_date_filters_use_the_shifted_dates(client, actors, cohort) -> None:
    rows = _rows(client, actors)
    days = sorted({r["acquired_on"] for r in rows})
    middle = days[len(days) // 2]
    got = _rows(client, actors, acquired_from=middle)
    assert got and all(r["acquired_on"] >= middle for r in got)
    assert len(got) == sum(r["acquired_on"] >= middle for r in rows)
    got = _rows(client, actors, acquired_to=middle)
    assert len(got) == sum(r["acquired_on"] <= middle for r in rows)
    got = _rows(client, actors, acquired_from=middle, acquired_to=middle)
    assert len(got) == sum(r["acquired_on"] == middle for r in rows) >= 1


@pytest.mark.parametrize(("params", "path"), [
    ({"limbb": "left_forearm"}, "query.limbb"),
    ({"patient_id": "x"}, "query.patient_id"),
    ({"limb": "arm"}, "query.limb"),
    ({"method": "video"}, "query.method"),
    ({"verdict": "maybe"}, "query.verdict"),
    ({"format": "xlsx"}, "query.format"),
    ({"site": "Site A"}, "query.site"),
    ({"acquired_from": "yesterday"}, "query.acquired_from"),
    ({"min_usable_s": "-1"}, "query.min_usable_s"),
    ({"limit": "0"}, "query.limit"),
    ({"cursor": "not-a-cursor"}, "query.cursor"),
    ({"format": "csv", "limit": "5"}, "query.limit"),
    ({"task": "resting"}, "query.task"),
    ({"medication_state": "OFF levodopa"}, "query.medication_state"),
])
def test_bad_or_unknown_filters_are_422_problems(client, actors, cohort, params, path) -> None:
    response = _get(client, actors, params)
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert path in [e["path"] for e in body["errors"]], body


def test_task_and_medication_state_filter_the_sessions(app, client, actors, cohort) -> None:
    from app.models import RecordingSession

    with session_scope(app.state.sessionmaker) as db:  # S2 was recorded at rest, OFF levodopa
        s2 = db.get(RecordingSession, cohort.sessions[1].session_id)
        s2.task, s2.medication_state = "rest", "off"
    everything = _rows(client, actors)
    rest = _rows(client, actors, task="rest")
    assert len(rest) == 3 and {r["session_ref"] for r in rest} == {
        next(r["session_ref"] for r in everything if r["dominant_frequency_hz"] == 5.5)}
    assert _rows(client, actors, task="rest", medication_state="off") == rest
    assert _rows(client, actors, task="rest", medication_state="on") == []
    assert len(_rows(client, actors, task="postural")) == len(everything) - 3


def test_dates_in_wrong_order_are_422(client, actors, cohort) -> None:
    response = _get(client, actors, {"acquired_from": "2026-12-02", "acquired_to": "2026-12-01"})
    assert response.status_code == 422 and "after acquired_to" in response.text


def test_cursor_pages_cover_every_row_once(client, actors, cohort) -> None:
    everything = _rows(client, actors)
    pages, cursor = [], None
    while True:
        params = {"limit": 4} | ({"cursor": cursor} if cursor else {})
        body = _get(client, actors, params).json()
        pages.append(body["rows"])
        cursor = body["next_cursor"]
        if cursor is None:
            break
    assert [len(p) for p in pages] == [4, 4, 4, 4]
    assert [r for p in pages for r in p] == everything
    # a filtered walk pages the filtered rows
    body = _get(client, actors, {"limit": 3, "method": "poff"}).json()
    rest = _get(client, actors, {"limit": 3, "method": "poff", "cursor": body["next_cursor"]})
    assert [r["method"] for r in body["rows"] + rest.json()["rows"]] == ["poff"] * 6


def test_a_cursor_of_another_key_is_refused(client, actors, cohort) -> None:
    from app.research.cursor import encode_cursor

    forged = encode_cursor(b"another key" * 4, f"{uuid.uuid4().hex}:1")
    assert _get(client, actors, {"cursor": forged}).status_code == 422


def _csv_rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text, newline="")))


@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_csv_is_rfc4180_and_matches_json(client, actors, cohort) -> None:
    response = _get(client, actors, {"format": "csv"})
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/csv")
    assert 'filename="cohort.csv"' in response.headers["content-disposition"]
    assert response.text.count("\r\n") == 17 and "\n" not in response.text.replace("\r\n", "")
    parsed = _csv_rows(response.text)
    expected = _rows(client, actors)
    assert len(parsed) == len(expected)
    for got, want in zip(parsed, expected, strict=True):
        assert got["pseudonym"] == want["pseudonym"] and got["method"] == want["method"]
        assert got["dominant_frequency_hz"] == ("" if want["dominant_frequency_hz"] is None
                                                else str(want["dominant_frequency_hz"]))
    # Accept negotiates the same export
    by_accept = _get(client, actors, headers={"Accept": "text/csv"})
    assert by_accept.headers["content-type"].startswith("text/csv")
    assert by_accept.text == response.text
    filtered = _csv_rows(_get(client, actors, {"format": "csv", "method": "kinect"}).text)
    assert len(filtered) == 4


def test_parquet_has_typed_columns_and_the_same_rows(client, actors, cohort) -> None:
    response = _get(client, actors, {"format": "parquet"})
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/vnd.apache.parquet"
    table = pq.read_table(io.BytesIO(response.content))
    assert table.schema.field("acquired_on").type == pa.date32()
    assert table.schema.field("dominant_frequency_hz").type == pa.float64()
    assert table.schema.field("n_windows").type == pa.int32()
    assert table.schema.field("limited").type == pa.bool_()
    expected = _rows(client, actors)
    assert table.num_rows == len(expected)
    assert table.column("pseudonym").to_pylist() == [r["pseudonym"] for r in expected]
    assert table.column("reference_frequency_hz").to_pylist() == [
        r["reference_frequency_hz"] for r in expected]
    accepted = _get(client, actors, headers={"Accept": "application/vnd.apache.parquet"})
    assert pq.read_table(io.BytesIO(accepted.content)).num_rows == len(expected)
    empty = _get(client, actors, {"format": "parquet", "algorithm_version": "none"})
    assert pq.read_table(io.BytesIO(empty.content)).num_rows == 0


def test_researchers_only_and_every_read_audited(app, client, actors, cohort) -> None:
    for who, status in [("clinician", 403), ("admin", 403), ("station", 403), ("none", 401)]:
        assert client.get(URL, headers=actors.headers(who)).status_code == status
    _get(client, actors, {"method": "poff"})
    _get(client, actors, {"format": "csv"})
    with session_scope(app.state.sessionmaker) as db:
        events = db.execute(select(AuditEvent.outcome, AuditEvent.actor_role, AuditEvent.detail)
                            .where(AuditEvent.action == "research.sessions")
                            .order_by(AuditEvent.id)).all()
    assert [(e.outcome, e.actor_role) for e in events] == [
        (Outcome.denied, "clinician"), (Outcome.denied, "admin"), (Outcome.denied, "station"),
        (Outcome.denied, None), (Outcome.allowed, "researcher"), (Outcome.allowed, "researcher")]
    assert "method=poff" in events[4].detail and "format=csv" in events[5].detail
