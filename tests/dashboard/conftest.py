"""Browser-test fixtures: a real uvicorn server on 127.0.0.1 over a database seeded by
the real ingest and the in-process pipeline, and Debian's Chromium through Playwright.

Seeding (once per test run that asks for ``live_server``): two sites, a clinician on
each, a station on site A; phantom sessions of patient ``MRN-1001`` uploaded with
:func:`app.ingest.service.ingest_bundle` (through :func:`app.dashboard.demo.seed_demo`)
and analysed by the in-process executor of :mod:`app.pipeline.inprocess`; one of them
(a wrist shaken for the whole recording) fails analysis. A last session is uploaded
with no executor running, so it stays queued. Patient ``MRN-2002`` exists without
sessions. Then uvicorn serves :func:`app.main.create_app` on a free port.

Every page opened through ``page`` has all its requests routed: any request to a host
other than 127.0.0.1 is aborted and recorded, and the test fails at teardown if there
was one (and on any uncaught JavaScript error).
"""
from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, sessionmaker

from app.core.config import Settings
from app.core.db import make_engine, make_sessionmaker, session_scope
from app.core.migrate import upgrade_head
from app.core.security import hash_password, hash_station_key
from app.dashboard.demo import DemoVisit, seed_demo
from app.models import Patient, RecordingSession, Role, SessionStatus, Site, Station, User
from tests.conftest import REPO_DIR, require_service
from tests.service.ingest_helpers import live_server as serve_app

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
SCREENSHOTS_DIR = REPO_DIR / "artifacts" / "screenshots"
VIEWPORT = {"width": 1366, "height": 768}
PASSWORD = "demo clinician password 42"
CLINICIAN_A = "clinician@site-a.example"
CLINICIAN_B = "clinician@site-b.example"
SECRET = "browser-test-secret-" + "y" * 40

#: The analysed sessions of MRN-1001: small phantoms, the tremor changing over visits.
#: Their context: OFF, ON (1.5 h after a dose, DBS on), OFF, all postural.
TEST_VISITS = (
    DemoVisit(days_ago=42, limb_side="right", freq_hz=5.8, peak_to_peak_mm=14.0, seconds=10.0,
              medication_state="off", hours_since_dose_h=12.0),
    DemoVisit(days_ago=21, limb_side="right", freq_hz=5.5, peak_to_peak_mm=16.0, seconds=10.0,
              accelerometer=False, medication_state="on", hours_since_dose_h=1.5,
              stimulation="on"),
    DemoVisit(days_ago=7, limb_side="right", freq_hz=5.3, peak_to_peak_mm=18.0, seconds=10.0,
              medication_state="off"),
    DemoVisit(days_ago=3, limb_side="right", freq_hz=5.2, peak_to_peak_mm=16.0, seconds=5.0,
              accelerometer=False, restless=True),
)
QUEUED_VISIT = (DemoVisit(days_ago=0.5, limb_side="left", freq_hz=5.0, peak_to_peak_mm=8.0,
                          seconds=4.0, accelerometer=False, shake_s=1.0),)
SEED_TIMEOUT_S = 600.0


@dataclass
class LiveServer:
    base_url: str
    settings: Settings
    factory: object
    patient_id: uuid.UUID
    other_patient_id: uuid.UUID
    sessions: dict[str, RecordingSession] = field(default_factory=dict)


def _wait_processed(factory, ids: list[uuid.UUID], timeout_s: float) -> list[RecordingSession]:
    deadline = time.monotonic() + timeout_s
    while True:
        with session_scope(factory) as db:
            rows = list(db.scalars(select(RecordingSession).where(RecordingSession.id.in_(ids))))
        if all(r.status in (SessionStatus.done, SessionStatus.failed) for r in rows):
            return rows
        if time.monotonic() > deadline:
            raise TimeoutError(f"sessions not analysed after {timeout_s:.0f} s: "
                               f"{[(r.id, r.status, r.stage) for r in rows]}")
        time.sleep(0.5)


def live_database(root: Path) -> tuple[Settings, Engine, sessionmaker[Session]]:
    """A migrated SQLite database under ``root`` and the test settings of a server on it
    (data folder ``root/data``, no broker)."""
    url = f"sqlite:///{root / 'tremor.db'}"
    upgrade_head(url)
    settings = Settings(env="test", database_url=url, secret_key=SECRET, research_key=SECRET,
                        data_dir=root / "data", broker_url=None)
    engine = make_engine(url)
    return settings, engine, make_sessionmaker(engine)


def clinic_station(site: Site) -> Station:
    """Site A's acquisition station (a key nobody uses: no upload goes through it)."""
    return Station(name="a-1", station_id="clinic-a-station-1", site=site,
                   key_hash=hash_station_key(f"tsk_{uuid.uuid4().hex}"), key_prefix="tsk_x")


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:

    from app.main import create_app
    from app.pipeline import handoff
    from app.pipeline.config import PipelineSettings
    from app.pipeline.inprocess import InProcessExecutor
    from app.store import LocalStore

    root = tmp_path_factory.mktemp("dashboard-live")
    settings, engine, factory = live_database(root)
    with session_scope(factory) as db:
        site_a, site_b = Site(name="Clinic A"), Site(name="Clinic B")
        pw = hash_password(PASSWORD)
        station = clinic_station(site_a)
        db.add_all([site_a, site_b, station,
                    User(email=CLINICIAN_A, password_hash=pw, role=Role.clinician, site=site_a),
                    User(email=CLINICIAN_B, password_hash=pw, role=Role.clinician, site=site_b)])
        db.flush()
        station_id = station.id
        other = Patient(site_id=site_a.id, external_id="MRN-2002", pseudonym="P-TESTOTHER2")
        db.add(other)
        db.flush()
        other_patient_id = other.id

    # The real pipeline, in this process, analyses what the real ingest stores.
    executor = InProcessExecutor(factory, LocalStore(settings.data_dir),
                                 PipelineSettings(sweep_every_s=0))
    previous = handoff.install(executor)
    try:
        ids = seed_demo(factory, settings, station_id, external_id="MRN-1001", visits=TEST_VISITS,
                        now=datetime.now(UTC), work_dir=root, width_px=480, height_px=270,
                        wait_each_s=SEED_TIMEOUT_S)
        rows = _wait_processed(factory, ids, SEED_TIMEOUT_S)
    finally:
        handoff.install(previous)
        executor.shutdown(wait=True)
    # No executor now: this upload stays queued.
    queued = seed_demo(factory, settings, station_id, external_id="MRN-1001", visits=QUEUED_VISIT,
                       work_dir=root, only_if_new=False, seed=2000, width_px=480, height_px=270)

    with session_scope(factory) as db:
        patient_id = db.scalar(select(Patient.id).where(Patient.external_id == "MRN-1001"))
        queued_row = db.get(RecordingSession, queued[0])
    done = sorted((r for r in rows if r.status is SessionStatus.done), key=lambda r: r.acquired_at)
    failed = [r for r in rows if r.status is SessionStatus.failed]
    assert len(done) == 3 and len(failed) == 1, [(r.status, r.error) for r in rows]

    with serve_app(create_app(settings)) as base_url:
        try:
            yield LiveServer(
                base_url=base_url, settings=settings, factory=factory,
                patient_id=patient_id, other_patient_id=other_patient_id,
                sessions={"first": done[0], "no_accel": done[1], "latest": done[2],
                          "failed": failed[0], "queued": queued_row},
            )
        finally:
            engine.dispose()


@pytest.fixture(scope="module")  # Playwright's event loop must not outlive the module
def browser():
    if not CHROMIUM.exists():
        require_service("chromium", f"{CHROMIUM} not found (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@dataclass
class Traffic:
    foreign: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    local: list[str] = field(default_factory=list)


@pytest.fixture
def traffic() -> Traffic:
    return Traffic()


@pytest.fixture
def page(browser, traffic: Traffic):
    """A fresh 1366x768 page whose every request must stay on 127.0.0.1."""
    context = browser.new_context(viewport=VIEWPORT)

    def route(r) -> None:
        url = r.request.url
        host = urlsplit(url).hostname
        if url.startswith(("data:", "blob:")) or host == "127.0.0.1":
            traffic.local.append(url)
            r.continue_()
        else:
            traffic.foreign.append(url)
            r.abort()

    context.route("**/*", route)
    pg = context.new_page()
    pg.on("pageerror", lambda exc: traffic.errors.append(str(exc)))
    pg.on("console", lambda msg: traffic.errors.append(msg.text) if msg.type == "error"
          and "401" not in msg.text and "404" not in msg.text else None)
    try:
        yield pg
    finally:
        context.close()
    assert not traffic.foreign, f"requests left the machine: {traffic.foreign}"
    assert not traffic.errors, f"JavaScript errors: {traffic.errors}"


def screenshot(page, name: str) -> Path:
    SCREENSHOTS_DIR.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS_DIR / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def login(page, base_url: str, email: str = CLINICIAN_A, password: str = PASSWORD, *,
          next_path: str | None = None) -> None:
    """Sign in with the keyboard only: type, Tab, type, Enter."""
    page.goto(base_url + "/" + (f"?next={next_path}" if next_path else ""))
    page.focus("#username")
    page.keyboard.type(email)
    page.keyboard.press("Tab")
    page.keyboard.type(password)
    page.keyboard.press("Enter")
    page.wait_for_url(f"{base_url}{next_path or '/patients'}*")

