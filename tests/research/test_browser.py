"""The research page in Debian's Chromium against a real server on PostgreSQL.

A synthetic cohort (``tests/research/bulk.py``) is served by uvicorn; a researcher
signs in, lands on the research page, filters the cohort, exports CSV and Parquet
(the files are read back) and sees the Bland-Altman plot and the scatter drawn from
the agreement endpoint. Every request must stay on 127.0.0.1 (``page`` fixture).
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from playwright.sync_api import expect

from app.analysis.method_names import METHODS, REFERENCE_METHOD
from app.analysis.methods import spec
from tests.dashboard.conftest import browser, page, screenshot, traffic  # noqa: F401

pytestmark = [pytest.mark.browser, pytest.mark.postgres]

from tests.research.conftest import CLINICIAN, PASSWORD, RESEARCHER  # noqa: E402


def _sign_in(pg, base_url: str, email: str) -> None:
    pg.goto(base_url + "/")
    pg.fill("#username", email)
    pg.fill("#password", PASSWORD)
    pg.keyboard.press("Enter")


def _plot_points(pg, selector: str) -> list[dict]:
    pg.wait_for_selector(f"{selector}[data-ready='1']", timeout=20_000)
    return json.loads(pg.evaluate(
        f"JSON.stringify(document.querySelector({json.dumps(selector)}).data"
        ".map(t => ({name: t.name, x: t.x, y: t.y})))"))


@pytest.mark.slow  # 7.7 s on the idle machine (fast tier: under 1 s a test)
def test_researcher_filters_exports_and_sees_the_agreement(page, research_server,  # noqa: F811
                                                           tmp_path: Path) -> None:
    base = research_server.base_url
    _sign_in(page, base, RESEARCHER)
    page.wait_for_url(f"{base}/research*")
    expect(page.locator("#cohort tbody tr")).to_have_count(180)  # 60 sessions x 3 methods
    assert "BULK-" not in page.content()  # no hospital id anywhere on the page
    first = page.locator("#cohort tbody tr").first.locator("th").inner_text()
    assert first.startswith("R-")
    # every method the reports can hold is offered: the filter, and the agreement
    # against the reference
    def offered(select: str) -> list[str]:
        return page.locator(f"{select} option").evaluate_all("os => os.map(o => o.value)")
    assert offered("#filters select[name=method]") == ["", *METHODS]
    assert offered("#agreement-form select[name=method]") == [
        m for m in METHODS if m != REFERENCE_METHOD]

    ba = _plot_points(page, "#bland-altman")
    sessions = next(t for t in ba if t["name"] == "sessions")
    assert len(sessions["x"]) > 10 and {t["name"] for t in ba} >= {"bias", "+1.96 SD"}
    scatter = _plot_points(page, "#scatter")
    assert len(next(t for t in scatter if t["name"] == "sessions")["x"]) == len(sessions["x"])
    summary = page.locator("#agreement-summary").inner_text()
    assert f"n = {len(sessions['x'])}" in summary and "limits of agreement" in summary
    screenshot(page, "research")

    page.select_option("#filters select[name=method]", "kinect")
    page.select_option("#filters select[name=verdict]", "tremor")
    page.click("#filters button[type=submit]")
    expect(page.locator("#cohort-status")).to_contain_text("rows")
    methods = set(page.locator("#cohort tbody td:nth-child(5)").all_inner_texts())
    verdicts = set(page.locator("#cohort tbody td:nth-child(6)").all_inner_texts())
    assert methods == {spec("kinect").short} and verdicts == {"tremor"}
    n_rows = page.locator("#cohort tbody tr").count()

    with page.expect_download() as download:
        page.click("#export-csv")
    csv_path = tmp_path / "cohort.csv"
    download.value.save_as(csv_path)
    lines = csv_path.read_text().splitlines()
    assert lines[0].startswith("pseudonym,site_code,session_ref,acquired_on")
    assert len(lines) == n_rows + 1 and all(",kinect,tremor," in line for line in lines[1:])

    with page.expect_download() as download:
        page.click("#export-parquet")
    table = pq.read_table(io.BytesIO(Path(download.value.path()).read_bytes()))
    assert table.num_rows == n_rows and set(table.column("method").to_pylist()) == {"kinect"}

    page.select_option("#agreement-form select[name=quantity]", "peak_to_peak")
    page.click("#agreement-form button[type=submit]")
    expect(page.locator("#agreement-summary")).to_contain_text(" mm")
    screenshot(page, "research-filtered")


@pytest.mark.slow  # 4.0 s on the idle machine (fast tier: under 1 s a test)
def test_a_bad_filter_is_explained_and_clinicians_are_refused(
        page, research_server, traffic) -> None:  # noqa: F811
    base = research_server.base_url
    _sign_in(page, base, RESEARCHER)
    page.wait_for_url(f"{base}/research*")
    page.fill("#filters input[name=acquired_from]", "2030-01-02")
    page.fill("#filters input[name=acquired_to]", "2030-01-01")
    page.click("#filters button[type=submit]")
    expect(page.locator("#cohort-status")).to_contain_text("invalid")
    page.click("#logout")
    page.wait_for_url(f"{base}/?*")

    _sign_in(page, base, CLINICIAN)
    page.wait_for_url(f"{base}/patients*")
    page.goto(base + "/research")
    expect(page.locator("#cohort-status")).to_contain_text("may not research.sessions")
    expect(page.locator("#agreement-summary")).to_contain_text("may not research.agreement")
    # the browser logs the answers this test asked for (422, 403); nothing else may be there
    expected = ("status of 422", "status of 403")
    traffic.errors[:] = [e for e in traffic.errors if not any(x in e for x in expected)]
