"""A session with the green-marker baseline in Debian's Chromium: its summary row, its
window tab and its line on the PSD and displacement figures, from a real analysis of a
phantom with a marker, stored through the pipeline's own store on the live server."""
from __future__ import annotations

import json
import uuid
from datetime import UTC, datetime

import pytest
from playwright.sync_api import expect

from tests.dashboard.conftest import PASSWORD, login, screenshot

CLINICIAN_M = "clinician@site-m.example"

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def marker_session(live_server, tmp_path_factory) -> uuid.UUID:
    from app.analysis import analyze_bundle
    from app.analysis.phantom import SimulationParams, simulate_bundle
    from app.core.db import session_scope
    from app.core.security import hash_password, hash_station_key
    from app.models import Role, SessionStatus, Site, Station, User
    from tests.pipeline.helpers import store_report
    from tests.service.support import add_patient, add_session

    result = simulate_bundle(tmp_path_factory.mktemp("marker"), SimulationParams(
        width=960, height=540, seconds=10.0, distance_m=2.0, freq_hz=5.6, peak_to_peak_mm=8.0,
        shake_s=2.0, seed=21, marker=True))
    report = analyze_bundle(result.bundle_dir)
    assert report.methods.marker is not None
    # A site of its own, so the other browser tests' patient lists stay as seeded.
    with session_scope(live_server.factory) as db:
        site = Site(name="Clinic M")
        station = Station(name="m-1", station_id="clinic-m-station-1", site=site,
                          key_hash=hash_station_key(f"tsk_{uuid.uuid4().hex}"), key_prefix="tsk_m")
        db.add_all([site, station, User(email=CLINICIAN_M, password_hash=hash_password(PASSWORD),
                                        role=Role.clinician, site=site)])
        db.flush()
        patient = add_patient(db, site, "MRN-3003")
        sid = add_session(db, patient, station, status=SessionStatus.done,
                          acquired_at=datetime(2026, 12, 2, 9, 0, tzinfo=UTC)).id
    store_report(live_server.factory, sid, report)
    return sid


def _figure_methods(page, selector: str) -> set[str]:
    page.wait_for_selector(f"{selector}[data-ready='1']", timeout=20_000)
    return set(json.loads(page.evaluate(
        f"JSON.stringify(document.querySelector({json.dumps(selector)}).data"
        ".map(t => (t.meta || {}).method).filter(m => m))")))


def test_the_marker_appears_in_the_session_report(page, live_server, marker_session):
    login(page, live_server.base_url, email=CLINICIAN_M)
    page.goto(f"{live_server.base_url}/sessions/{marker_session}")
    row = page.locator("#summary tbody tr[data-method='marker']")
    expect(row).to_contain_text("Green marker (baseline)")
    expect(row).to_contain_text("Tremor measured")
    expect(page.locator("#summary tbody tr")).to_have_count(5)
    assert "marker" in _figure_methods(page, "#psd")
    assert "marker" in _figure_methods(page, "#displacement")
    tab = page.locator("button.tab[data-method='marker']")
    expect(tab).to_have_text("Green marker (baseline)")
    page.click("#technical > summary")  # the window table is a technical detail
    tab.click()
    expect(tab).to_have_attribute("aria-pressed", "true")
    screenshot(page, "session-marker")
