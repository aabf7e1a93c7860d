"""The clinical reading in Debian's Chromium: the headline with the rating-scale estimate,
"no tremor" as a result with its detection limit (list, trend, table, report), the
change line, the visit summary on one A4 page and its DiagnosticReport, no horizontal
scroll on a phone and a tablet, a note draft kept across an expiry, the skip link.

The server is the real app over SQLite; the patient's stored reports carry the clinical
numbers (``tests/dashboard/clinical_seed.py``), stored through the pipeline's real path:
no analysis runs here, so the fixture is quick.
"""
from __future__ import annotations

import json
import re
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pypdfium2 as pdfium
import pytest
from fhir.resources.R4B.diagnosticreport import DiagnosticReport
from playwright.sync_api import expect

from app.core.db import session_scope
from app.core.security import hash_password
from app.models import Role, Site, User
from tests.conftest import REPO_DIR
from tests.dashboard.clinical_seed import seed_clinical_patient
from tests.dashboard.conftest import (
    CLINICIAN_A,
    PASSWORD,
    clinic_station,
    live_database,
    login,
    screenshot,
)
from tests.service.ingest_helpers import live_server as serve_app

pytestmark = [pytest.mark.browser, pytest.mark.slow]

PRINT_DIR = REPO_DIR / "artifacts" / "print"
#: The two screens the issue names (CSS px): a phone and a tablet, portrait.
PHONE = {"width": 412, "height": 915}
TABLET = {"width": 768, "height": 1024}
RESEARCHER = "researcher@site-a.example"
#: Shortest plot the clinic reads beside its legend (px).
MIN_PLOT_PX = 280


@dataclass
class ReadingServer:
    base_url: str
    patient_id: uuid.UUID
    ids: dict[str, uuid.UUID]


@pytest.fixture(scope="module")
def reading_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ReadingServer]:
    from app.main import create_app

    root = tmp_path_factory.mktemp("reading-live")
    settings, engine, factory = live_database(root)
    with session_scope(factory) as db:
        site = Site(name="Clinic A")
        station = clinic_station(site)
        pw = hash_password(PASSWORD)
        db.add_all([site, station,
                    User(email=CLINICIAN_A, password_hash=pw, role=Role.clinician, site=site),
                    User(email=RESEARCHER, password_hash=pw, role=Role.researcher, site=site)])
        db.flush()
        site_id, station_id = site.id, station.id
    patient_id, ids = seed_clinical_patient(factory, site_id, station_id, "MRN-3003",
                                            datetime.now(UTC))
    with serve_app(create_app(settings)) as base_url:
        try:
            yield ReadingServer(base_url=base_url, patient_id=patient_id, ids=ids)
        finally:
            engine.dispose()


def _report(page, server: ReadingServer, name: str) -> None:
    page.goto(f"{server.base_url}/sessions/{server.ids[name]}")
    page.wait_for_selector("body[data-plots-drawn]", timeout=30_000)


def test_the_headline_of_a_tremor_session(page, reading_server):
    login(page, reading_server.base_url)
    _report(page, reading_server, "v3_right_postural")
    sentence = page.locator("#headline-sentence")
    expect(sentence).to_have_text("Tremor measured: 5.2 Hz, 36.0 mm peak-to-peak "
                                  "(95 % interval 31.0-41.5 mm)")
    expect(page.locator("#headline-heading")).to_contain_text("postural")
    row = page.locator("#estimates tr[data-item='3.15']")
    expect(row).to_contain_text("3, estimate from the measurement")
    expect(page.locator("#estimates tr[data-item='4a'] td.estimate")).to_contain_text(
        "between 2.5 and 3")
    # the change line on the patient's later comparable session
    change = page.locator("#change")
    expect(change).to_contain_text("beyond measurement noise")
    expect(change).to_contain_text("1.64 ×")
    expect(page.locator("#mdc")).to_contain_text("minimal detectable change")
    # the windows' spread in words a clinician reads, not a statistics abbreviation
    expect(page.locator("#summary thead")).to_contain_text("(spread)")
    expect(page.locator("#summary thead")).not_to_contain_text("IQR")
    # engineering detail waits behind its disclosure
    expect(page.locator("#quality")).to_be_hidden()
    page.click("#technical > summary")
    expect(page.locator("#quality")).to_be_visible()
    # the clinician's rating, saved beside the estimate
    page.select_option("#rating-3\\.15", "3")
    page.click("#estimates tr[data-item='3.15'] .save-rating")
    expect(row.locator(".rating-status")).to_contain_text("version 1")
    screenshot(page, "reading-tremor")
    # the comparison: both headlines and B against A
    ids = reading_server.ids
    page.goto(f"{reading_server.base_url}/compare?a={ids['v2_right_postural']}"
              f"&b={ids['v3_right_postural']}")
    expect(page.locator("#headlines li[data-session='B']")).to_contain_text(
        "36.0 mm peak-to-peak (95 % interval 31.0-41.5 mm)")
    expect(page.locator("#headlines li[data-session='B']")).to_contain_text(
        "MDS-UPDRS 3.15 (postural tremor of the hands): 3, estimate from the measurement")
    expect(page.locator("#change")).to_contain_text("1.64 × session A")


def test_no_tremor_is_a_result_everywhere(page, reading_server):
    login(page, reading_server.base_url)
    row = page.locator("#patients tbody tr", has_text="MRN-3003")
    expect(row.locator("li[data-limb='left_forearm']")).to_contain_text(
        "No tremor detected (under 0.9 mm)")
    page.goto(f"{reading_server.base_url}/patients/{reading_server.patient_id}")
    page.wait_for_selector("body[data-plots-drawn]", timeout=30_000)
    left = page.locator(f"#sessions tr[data-session='{reading_server.ids['v3_left_postural']}']")
    expect(left.locator("td.verdict")).to_have_text("No tremor detected (under 0.9 mm)")
    expect(left).not_to_contain_text("limited")
    nothing = page.locator(f"#sessions tr[data-session='{reading_server.ids['v3_right_kinetic']}']")
    expect(nothing.locator("td.verdict")).to_have_text("Not measurable")
    # the amplitude trend: the no-tremor marker with the detection limit as its bar
    traces = json.loads(page.evaluate(
        "JSON.stringify(document.querySelector('#trend-amplitude-left_forearm').data"
        ".map(t => ({role: (t.meta || {}).role, n: (t.x || []).length,"
        " bar: t.error_y ? t.error_y.array : null})))"))
    (none,) = [t for t in traces if t["role"] == "no_tremor"]
    assert none["n"] == 3 and all(b > 0 for b in none["bar"])
    ticks = page.evaluate("document.querySelector('#trend-amplitude-left_forearm')"
                          ".layout.yaxis.ticktext")
    assert "no tremor" in ticks
    _report(page, reading_server, "v3_left_postural")
    expect(page.locator("#headline-sentence")).to_have_text(
        "No tremor detected: a tremor of 0.9 mm peak-to-peak or more would have been seen")
    expect(page.locator("#summary tr[data-method='poff']")).not_to_contain_text("limited evidence")
    _report(page, reading_server, "v3_right_kinetic")
    expect(page.locator("#headline-sentence")).to_contain_text("Not measurable: no window")
    expect(page.locator("#headline-advice")).to_contain_text("What to do: Record again")
    screenshot(page, "reading-not-measurable")


def test_the_visit_summary_prints_on_one_a4_page(page, reading_server, tmp_path):
    login(page, reading_server.base_url)
    page.goto(f"{reading_server.base_url}/patients/{reading_server.patient_id}")
    tremor = reading_server.ids["v3_right_postural"]
    page.click(f"#sessions tr[data-session='{tremor}'] a.visit-link")
    page.wait_for_url(f"**/visits/{tremor}")
    page.wait_for_selector("body[data-ready='1']")
    expect(page.locator("#visit-rows tbody tr")).to_have_count(4)
    expect(page.locator("#asymmetry")).to_contain_text("Right only")
    PRINT_DIR.mkdir(parents=True, exist_ok=True)
    pdf_path = PRINT_DIR / "visit-summary.pdf"
    page.emulate_media(media="print")
    page.pdf(path=str(pdf_path), format="A4", prefer_css_page_size=True, print_background=True)
    page.emulate_media(media="screen")
    pdf = pdfium.PdfDocument(str(pdf_path))
    assert len(pdf) == 1, f"{len(pdf)} pages"
    text = pdf[0].get_textpage().get_text_range()
    assert "Patient MRN-3003" in text and "No tremor detected" in text
    assert "estimate from the measurement" in text or "Estimates from the measurement" in text
    assert "Sign out" not in text
    # the same visit as a DiagnosticReport that fhir.resources accepts
    with page.expect_download() as got:
        page.click("#fhir-link")
    body = json.loads(Path(got.value.path()).read_text(encoding="utf-8"))
    report = DiagnosticReport.model_validate(body)
    assert len(report.result) == 4 and report.subject.identifier.value == "MRN-3003"


PAGES = ("/patients", "/patients/{patient}", "/sessions/{tremor}", "/sessions/{none}",
         "/compare?a={before}&b={tremor}", "/visits/{tremor}")


@pytest.mark.parametrize("viewport", [PHONE, TABLET], ids=["phone", "tablet"])
def test_no_horizontal_scroll_and_tall_plots(page, reading_server, viewport):
    page.set_viewport_size(viewport)
    page.goto(reading_server.base_url + "/")
    page.wait_for_selector("#username")
    assert page.evaluate("document.documentElement.scrollWidth") <= viewport["width"]
    login(page, reading_server.base_url)
    ids = reading_server.ids
    fill = {"patient": reading_server.patient_id, "tremor": ids["v3_right_postural"],
            "none": ids["v3_left_postural"], "before": ids["v2_right_postural"]}
    assert page.evaluate("document.documentElement.scrollWidth") <= viewport["width"]
    for path in PAGES:
        page.goto(reading_server.base_url + path.format(**fill))
        if "/visits/" in path:
            page.wait_for_selector("body[data-ready='1']")
        elif "/compare" in path:
            page.wait_for_selector("#psd[data-ready='1']", timeout=30_000)
        elif path != "/patients":
            page.wait_for_selector("body[data-plots-drawn]", timeout=30_000)
        else:
            page.wait_for_selector("#patients tbody tr")
        width = page.evaluate("document.documentElement.scrollWidth")
        assert width <= viewport["width"], (path, width)
        expect(page.locator("#logout")).to_be_in_viewport()
        # every drawn plot's data area (not its legend) is at least MIN_PLOT_PX tall
        heights = page.evaluate("[...document.querySelectorAll('.js-plotly-plot')]"
                                ".filter(n => n.offsetParent !== null)"
                                ".map(n => n._fullLayout._size.h)")
        assert all(h >= MIN_PLOT_PX for h in heights), (path, heights)
        name = "phone" if viewport is PHONE else "tablet"
        screenshot(page, f"reading-{name}-{path.split('/')[1].split('?')[0]}")
    # the researchers' page too
    page.goto(reading_server.base_url + "/")  # the sign-in page keeps no timer
    page.evaluate("sessionStorage.clear()")
    login(page, reading_server.base_url, RESEARCHER, next_path="/research")
    page.wait_for_selector("#cohort tbody tr", timeout=30_000)
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= viewport["width"], ("/research", width)
    expect(page.locator("#logout")).to_be_in_viewport()


def test_a_note_typed_across_an_expiry_survives(page, reading_server):
    login(page, reading_server.base_url)
    _report(page, reading_server, "v3_right_postural")
    page.fill("#note-text", "tremor worse on the right since the last visit")
    # the token ends in 3 s and the page was not used since it was issued: the warning,
    # then the sign-in page
    page.evaluate("sessionStorage.setItem('tremor.issued_ms', String(Date.now()));"
                  "sessionStorage.setItem('tremor.expires_ms', String(Date.now() + 3000))")
    expect(page.locator("#session-warning")).to_be_visible(timeout=5_000)
    expect(page.locator("#session-warning")).to_contain_text("Drafts are kept")
    page.wait_for_url(re.compile(r"/\?.*reason=expired"), timeout=10_000)
    page.fill("#username", CLINICIAN_A)
    page.fill("#password", PASSWORD)
    page.keyboard.press("Enter")
    page.wait_for_url(f"**/sessions/{reading_server.ids['v3_right_postural']}")
    expect(page.locator("#note-text")).to_have_value(
        "tremor worse on the right since the last visit")


def test_a_page_in_use_renews_its_token(page, reading_server):
    login(page, reading_server.base_url)
    _report(page, reading_server, "v3_right_postural")
    before = page.evaluate("sessionStorage.getItem('tremor.token')")
    # less than a third of the lifetime left, then a key pressed: renewed, no warning
    page.evaluate("sessionStorage.setItem('tremor.issued_ms', String(Date.now() - 300000));"
                  "sessionStorage.setItem('tremor.expires_ms', String(Date.now() + 90000))")
    with page.expect_response("**/api/v1/auth/renew") as renewed:
        page.focus("#note-text")
        page.keyboard.type("x")
    assert renewed.value.status == 200
    page.wait_for_function(f"sessionStorage.getItem('tremor.token') !== {json.dumps(before)}")
    left_s = page.evaluate("(Number(sessionStorage.getItem('tremor.expires_ms')) - Date.now())"
                           " / 1000")
    assert left_s > 25 * 60
    expect(page.locator("#session-warning")).to_have_count(0)


def test_skip_to_sessions_passes_the_plots(page, reading_server):
    login(page, reading_server.base_url)
    page.goto(f"{reading_server.base_url}/patients/{reading_server.patient_id}")
    page.wait_for_selector("body[data-plots-drawn]", timeout=30_000)
    page.keyboard.press("Tab")
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.textContent") == "Skip to sessions"
    page.keyboard.press("Enter")
    page.keyboard.press("Tab")
    focused = page.evaluate("document.activeElement.closest('#sessions') !== null")
    assert focused, page.evaluate("document.activeElement.outerHTML")
