"""Helpers of the pipeline tests: stored sessions, worker subprocesses, polling.

Sessions are stored the way ingest stores them (files in the content-addressed
store, one ``stored_files`` row per bundle path) without going through HTTP, so each
test controls exactly which sessions exist and when their messages are sent.
"""
from __future__ import annotations

import hashlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from app.analysis.io.bundle_writer import bundle_files, sha256_file
from app.core.db import session_scope
from app.models import (
    Patient,
    RecordingSession,
    SessionStatus,
    Site,
    Station,
    StoredFile,
)
from app.models.analysis import AnalysisRun, ProcessingRequest
from app.store import CreatedObjects, LocalStore, ObjectStore
from app.store.scratch import Scratch

REPO_DIR = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Clinic:
    site_id: uuid.UUID
    station_id: uuid.UUID
    patient_id: uuid.UUID


def make_clinic(factory: sessionmaker[Session], name: str = "Test clinic") -> Clinic:
    with session_scope(factory) as db:
        site = Site(name=f"{name} {uuid.uuid4().hex[:6]}")
        station = Station(name="station-1", station_id=f"st-{uuid.uuid4().hex[:8]}", site=site,
                          key_hash=uuid.uuid4().hex + uuid.uuid4().hex, key_prefix="tsk_test")
        db.add_all([site, station])
        db.flush()
        patient = Patient(site_id=site.id, external_id=f"MRN-{uuid.uuid4().hex[:6]}",
                          pseudonym=f"P-{uuid.uuid4().hex[:10].upper()}")
        db.add(patient)
        db.flush()
        return Clinic(site.id, station.id, patient.id)


def store_session(factory: sessionmaker[Session], data_dir: Path | ObjectStore, bundle_dir: Path,
                  clinic: Clinic, *, acquired_at: datetime | None = None,
                  limb: str = "right_forearm", created_ago_s: float = 0.0) -> uuid.UUID:
    """Store ``bundle_dir`` as a new ``queued`` session of ``clinic``'s patient.

    ``created_ago_s`` back-dates the row (a session whose message was lost long ago).
    ``data_dir``: a local store's folder, or any object store.
    """
    store = data_dir if isinstance(data_dir, ObjectStore) else LocalStore(data_dir)
    scratch = Scratch(data_dir if isinstance(data_dir, Path) else Path(tempfile.gettempdir()))
    rows = []
    listing = hashlib.sha256()
    for rel in bundle_files(bundle_dir):
        sha = sha256_file(bundle_dir / rel)
        tmp = scratch.new_file_path()
        shutil.copyfile(bundle_dir / rel, tmp)
        store.put_file(tmp, sha, CreatedObjects())
        rows.append((rel, sha, (bundle_dir / rel).stat().st_size))
        listing.update(f"{rel}:{sha}\n".encode())
    listing.update(uuid.uuid4().bytes)  # each stored copy is its own upload
    created = datetime.now(UTC) - timedelta(seconds=created_ago_s)
    with session_scope(factory) as db:
        session = RecordingSession(
            patient_id=clinic.patient_id, station_id=clinic.station_id,
            acquired_at=acquired_at or datetime(2026, 12, 1, 10, 0, tzinfo=UTC), limb=limb,
            pose="outstretched", clothing="t-shirt", bundle_sha256=listing.hexdigest(),
            bundle_size_bytes=sum(r[2] for r in rows), status=SessionStatus.queued,
            created_at=created, updated_at=created,
        )
        db.add(session)
        db.flush()
        db.add_all(StoredFile(session_id=session.id, role=rel, sha256=sha, size_bytes=size)
                   for rel, sha, size in rows)
        return session.id


def session_state(factory: sessionmaker[Session], session_id: uuid.UUID
                  ) -> tuple[SessionStatus, str | None, str | None, float | None]:
    with session_scope(factory) as db:
        s = db.get(RecordingSession, session_id)
        return s.status, s.error, s.stage, s.progress_pct


def run_count(factory: sessionmaker[Session], session_id: uuid.UUID) -> int:
    with session_scope(factory) as db:
        return int(db.scalar(select(func.count()).select_from(AnalysisRun)
                             .where(AnalysisRun.session_id == session_id)))


def requests_of(factory: sessionmaker[Session], session_id: uuid.UUID) -> list[ProcessingRequest]:
    with session_scope(factory) as db:
        return list(db.scalars(select(ProcessingRequest)
                               .where(ProcessingRequest.session_id == session_id)))


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str,
             on_timeout: Callable[[], str] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    extra = on_timeout() if on_timeout else ""
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}\n{extra}")


def wait_terminal(factory: sessionmaker[Session], session_ids: list[uuid.UUID],
                  timeout_s: float, logs: Callable[[], str] | None = None) -> dict:
    """Wait until every session is done or failed, then each one's :func:`session_state`.

    Each poll is one count query (``bench/workers_scale.py`` waits with this too: the
    wait takes little of the CPU the workers use); a timeout says the states reached."""
    still_open = select(func.count()).select_from(RecordingSession).where(
        RecordingSession.id.in_(session_ids),
        RecordingSession.status.not_in((SessionStatus.done, SessionStatus.failed)))

    def ended() -> bool:
        with session_scope(factory) as db:
            return db.scalar(still_open) == 0

    def states() -> dict:
        return {sid: session_state(factory, sid) for sid in session_ids}

    wait_for(ended, timeout_s, "sessions to finish",
             lambda: f"states: {states()}\n{logs() if logs else ''}")
    return states()


def analyse_in_worker(factory: sessionmaker[Session], *, database_url: str, broker_url: str,
                      queue: str, sender, bundle_dir: Path, tmp_path: Path,
                      timeout_s: float) -> tuple[uuid.UUID, tuple]:
    """Store ``bundle_dir`` as a session of a new clinic, have one real worker analyse it,
    and return the session id and its terminal state (:func:`session_state`)."""
    data_dir = tmp_path / "data"
    sid = store_session(factory, data_dir, bundle_dir, make_clinic(factory))
    worker = WorkerProcess(worker_env(database_url=database_url, broker_url=broker_url,
                                      data_dir=data_dir, queue=queue),
                           tmp_path / "worker.log", name="w")
    try:
        send(sender, queue, sid)
        states = wait_terminal(factory, [sid], timeout_s, lambda: worker.log()[-4000:])
    finally:
        worker.stop()
    return sid, states[sid]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tremor_executable() -> list[str]:
    script = Path(sys.executable).parent / "tremor"
    return [str(script)] if script.exists() else [sys.executable, "-m", "app.cli"]


class WorkerProcess:
    """A real ``tremor worker --pool solo`` subprocess with its own log file."""

    def __init__(self, env: dict[str, str], log_path: Path, *, name: str, pool: str = "solo",
                 extra_args: tuple[str, ...] = (), private_dir: Path | None = None):
        """``private_dir``: run as a host of its own, in a mount namespace where this
        folder is a private tmpfs (``unshare -m``, root only): what the worker writes
        there no other process sees, and it is gone with the worker."""
        self.log_path = log_path
        self._log = open(log_path, "ab")  # noqa: SIM115 - the worker writes it until stop()
        if pool == "prefork":
            extra_args = ("--concurrency", "1", *extra_args)
        args = [*tremor_executable(), "worker", "--pool", pool, "--loglevel", "INFO",
                "--hostname", f"{name}@%h", *extra_args]
        if private_dir is not None:
            private_dir.mkdir(parents=True, exist_ok=True)
            args = ["unshare", "-m", "--propagation", "private", "sh", "-c",
                    'mount -t tmpfs -o size=512m,mode=0700 tmpfs "$0" && exec "$@"',
                    str(private_dir), *args]
        self.proc = subprocess.Popen(args, env=env, cwd=REPO_DIR, stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def kill_children(self) -> None:
        """SIGKILL the prefork children (a killed pool process leaves any orphan)."""
        import psutil

        for child in psutil.Process(self.proc.pid).children(recursive=True):
            child.kill()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()


#: This test session's own secrets for worker processes (never the public defaults).
_WORKER_SECRET_KEY = secrets.token_urlsafe(48)
_WORKER_RESEARCH_KEY = secrets.token_urlsafe(48)


def worker_env(*, database_url: str, broker_url: str, data_dir: Path, queue: str,
               pause_at: str | None = None, pause_dir: Path | None = None,
               **pipeline: str) -> dict[str, str]:
    """The environment of a test worker: short leases and sweeps so recovery takes seconds."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("TREMOR_")}
    env.update({
        "TREMOR_ENV": "development", "TREMOR_DATABASE_URL": database_url,
        # a worker on a configured database refuses the public development secrets
        "TREMOR_SECRET_KEY": _WORKER_SECRET_KEY, "TREMOR_RESEARCH_KEY": _WORKER_RESEARCH_KEY,
        "TREMOR_BROKER_URL": broker_url, "TREMOR_DATA_DIR": str(data_dir),
        "TREMOR_PIPELINE_ANALYSIS_QUEUE": queue,
        "TREMOR_PIPELINE_CONTROL_QUEUE": queue + ".control",
        "TREMOR_PIPELINE_LEASE_S": "3", "TREMOR_PIPELINE_REQUEUE_AFTER_S": "2",
        "TREMOR_PIPELINE_SWEEP_EVERY_S": "1", "TREMOR_PIPELINE_RETRY_BACKOFF_S": "0.5",
        "TREMOR_PIPELINE_PROGRESS_INTERVAL_S": "0.2", "OMP_NUM_THREADS": "1",
        "PYTHONUNBUFFERED": "1",
    })
    env.update({f"TREMOR_PIPELINE_{k.upper()}": v for k, v in pipeline.items()})
    if pause_at:
        env["TREMOR_PIPELINE_TEST_PAUSE_AT"] = pause_at
        env["TREMOR_PIPELINE_TEST_PAUSE_DIR"] = str(pause_dir)
    return env


def send(client, queue: str, session_id: uuid.UUID, request_id: uuid.UUID | None = None,
         task_id: str | None = None) -> str:
    """Publish one ``process_session`` message as the API does."""
    kwargs = {"request_id": str(request_id)} if request_id else {}
    result = client.send_task("tremor.process_session", args=[str(session_id)], kwargs=kwargs,
                              queue=queue, task_id=task_id)
    return result.id


def bare_session(factory: sessionmaker[Session], clinic: Clinic, *,
                 acquired_at: datetime | None = None, created_ago_s: float = 0.0,
                 limb: str = "right_forearm") -> uuid.UUID:
    """A ``queued`` session row without files (for the claim, store and sweep rules)."""
    created = datetime.now(UTC) - timedelta(seconds=created_ago_s)
    with session_scope(factory) as db:
        s = RecordingSession(
            patient_id=clinic.patient_id, station_id=clinic.station_id,
            acquired_at=acquired_at or datetime(2026, 12, 1, 10, 0, tzinfo=UTC), limb=limb,
            pose="outstretched", clothing=None, bundle_sha256=uuid.uuid4().hex * 2,
            bundle_size_bytes=1, status=SessionStatus.queued, created_at=created,
            updated_at=created)
        db.add(s)
        db.flush()
        return s.id


def store_report(factory: sessionmaker[Session], session_id: uuid.UUID, report) -> None:
    """Store ``report`` as the session's next run, through the real request, lease and
    store path (no worker)."""
    from app.pipeline.config import PipelineSettings
    from app.pipeline.requests import ensure_upload_request
    from app.pipeline.run import Run

    with session_scope(factory) as db:
        request_id = ensure_upload_request(db, session_id)
    run = Run.claim(factory, request_id, f"test/{uuid.uuid4().hex}", PipelineSettings())
    assert run.held
    run.store(report, report.parameters.model_dump(mode="json"), {})


def small_report(freq_hz: float = 5.0, peak_to_peak_mm: float = 6.0, *, accelerometer: bool = True,
                 n_windows: int = 3):
    """A schema-valid report document with ``n_windows`` windows per method."""
    from app.analysis.quality import summarize
    from app.analysis.report import (
        Alignment,
        AnalysisParameters,
        MethodResult,
        Methods,
        Psd,
        Report,
        SessionFacts,
        WindowQuality,
        WindowResult,
    )

    def method(f: float, a: float) -> MethodResult:
        windows = [WindowResult(start_s=2.0 * i, duration_s=4.0, dominant_frequency_hz=f,
                                burg_frequency_hz=f, lsq_frequency_hz=f, peak_to_peak_mm=a,
                                rms_mm=a / 8 ** 0.5, usable=True,
                                quality=WindowQuality(snr_db=20.0),
                                psd=Psd(frequency_hz=[4.0, 5.0, 6.0], power=[0.1, 1.0, 0.1]))
                   for i in range(n_windows)]
        return MethodResult(windows=windows, summary=summarize(windows))

    return Report(
        algorithm_version="test-1", parameters=AnalysisParameters(),
        session=SessionFacts(acquired_at=datetime(2026, 12, 1, 10, 0, tzinfo=UTC),
                             station_id="st", limb="right_forearm", pose="outstretched",
                             duration_s=8.0, n_frames=240, fps=30.0, video_width=320,
                             video_height=180, video_codec="h264", body_id="1"),
        methods=Methods(poff=method(freq_hz, peak_to_peak_mm), kinect=method(freq_hz + 0.1, 10.0),
                        accelerometer=method(freq_hz, peak_to_peak_mm * 1.02) if accelerometer
                        else None),
        alignment=Alignment(offset_s=2.37, ncc_peak=0.9, drift_ppm=40.0, lag_s=[0.0],
                            ncc=[0.9]) if accelerometer else None,
    )
