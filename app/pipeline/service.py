"""The real work of one delivery: claim, materialise, analyse, store.

:func:`process_request` is what both executors run (the Celery task in
``workers/tasks.py`` and the embedded thread pool): the same code path whether the
clinic has one machine or many. It returns an :class:`Outcome` for expected endings
and raises only transient errors (database or broker connection), which the caller
retries with backoff; :func:`is_transient` says which those are.
"""
from __future__ import annotations

import enum
import logging
import os
import random
import socket
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.exc import DBAPIError, DisconnectionError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from sqlalchemy.orm import Session, sessionmaker

from app.analysis.errors import AnalysisError
from app.analysis.report import AnalysisParameters, Report
from app.core.db import session_scope
from app.ingest.storage import ObjectStore
from app.models import RecordingSession, SessionStatus, StoredFile, utcnow
from app.pipeline.bundle import StoredEntry, materialise_bundle
from app.pipeline.config import PipelineSettings
from app.pipeline.hooks import pause_point
from app.pipeline.leases import (
    Claim,
    ClaimKind,
    LeaseKeeper,
    claim_request,
    fail_request,
    release_request,
)
from app.pipeline.store import LeaseLost, store_run

log = logging.getLogger(__name__)

#: Overall percent at the start of each stage (the analysis reports 0..1 within one).
STAGE_START_PCT = {"decode": 0.0, "flow": 10.0, "spectra": 60.0, "accelerometer": 75.0,
                   "alignment": 85.0, "store": 95.0}
_STAGE_END_PCT = {"decode": 10.0, "flow": 60.0, "spectra": 75.0, "accelerometer": 85.0,
                  "alignment": 95.0, "store": 100.0}


class OutcomeKind(enum.StrEnum):
    done = "done"
    failed = "failed"
    duplicate = "duplicate"        # finished already, or running elsewhere: dropped
    busy = "busy"                  # another request of the session runs: try later
    gone = "gone"
    exhausted = "exhausted"        # redelivery cap reached: failed
    lease_lost = "lease_lost"      # someone else took over: this attempt stored nothing


@dataclass(frozen=True)
class Outcome:
    kind: OutcomeKind
    request_id: uuid.UUID
    retry_after_s: float = 0.0
    run_number: int | None = None
    error: str | None = None


class Transient(Exception):
    """Wraps a transient error with the owner of the attempt, for a retry that may
    take over the attempt's lease at once (its release may not have been stored)."""

    def __init__(self, cause: BaseException, owner: str):
        super().__init__(f"{type(cause).__name__}: {cause}")
        self.cause, self.owner = cause, owner


def is_transient(exc: BaseException) -> bool:
    """Database or broker connection trouble: worth retrying with backoff."""
    if isinstance(exc, Transient):
        return True
    if isinstance(exc, (OperationalError, DisconnectionError, PoolTimeout)):
        return True
    if isinstance(exc, DBAPIError) and exc.connection_invalidated:
        return True
    try:
        import kombu.exceptions
        import redis.exceptions
    except ImportError:  # pragma: no cover - both are dependencies
        return False
    return isinstance(exc, (redis.exceptions.ConnectionError, redis.exceptions.TimeoutError,
                            kombu.exceptions.OperationalError, ConnectionError))


def backoff_s(retries: int, settings: PipelineSettings) -> float:
    """Exponential backoff with full jitter: uniform in [0, min(cap, base * 2**retries)]
    (jitter spreads the retries of many workers after a shared outage)."""
    return random.uniform(0.0, min(settings.retry_backoff_max_s,
                                   settings.retry_backoff_s * (2 ** retries)))


def attempt_owner(tag: str) -> str:
    """A lease owner naming the host, the process and this attempt."""
    return f"{socket.gethostname()}:{os.getpid()}/{tag}/{uuid.uuid4().hex[:8]}"


class ProgressWriter:
    """The analysis' ``progress(stage, fraction)`` callback: writes stage and percent.

    A write per stage change and at most one per ``interval_s`` within a stage; a
    failed write is logged, not raised (progress is informative, the result is not).
    Raises :class:`LeaseLost` when the lease keeper saw the lease go, to stop work
    that could no longer be stored.
    """

    def __init__(self, factory: sessionmaker[Session], session_id: uuid.UUID,
                 interval_s: float, lost: threading.Event):
        self.factory, self.session_id, self.interval_s, self.lost = (
            factory, session_id, interval_s, lost)
        self._stage: str | None = None
        self._last = 0.0
        self._pct = 0.0

    def __call__(self, stage: str, fraction: float) -> None:
        if self.lost.is_set():
            raise LeaseLost(f"lease lost during {stage}")
        start, end = STAGE_START_PCT.get(stage), _STAGE_END_PCT.get(stage)
        if start is None or end is None:
            start, end = 0.0, 100.0
        fraction = min(max(float(fraction), 0.0), 1.0)
        # Monotonic: the analysis may revisit a stage (accelerometer after alignment).
        pct = max(round(start + (end - start) * fraction, 1), self._pct)
        self._pct = pct
        now = time.monotonic()
        changed = stage != self._stage
        if changed or now - self._last >= self.interval_s:
            self._stage, self._last = stage, now
            try:
                with session_scope(self.factory) as db:
                    db.execute(
                        update(RecordingSession)
                        .where(RecordingSession.id == self.session_id,
                               RecordingSession.status == SessionStatus.processing)
                        .values(stage=stage, progress_pct=pct)
                        .execution_options(synchronize_session=False)
                    )
            except Exception:
                log.warning("session %s: progress write failed", self.session_id, exc_info=True)
        if changed and stage != "store":  # "store" pauses inside the store transaction
            pause_point(stage)  # test hook, see app.pipeline.hooks


def _stored_entries(factory: sessionmaker[Session], session_id: uuid.UUID) -> list[StoredEntry]:
    with session_scope(factory) as db:
        rows = db.execute(
            select(StoredFile.role, StoredFile.sha256, StoredFile.size_bytes)
            .where(StoredFile.session_id == session_id)
        ).all()
    return [StoredEntry(r.role, r.sha256, r.size_bytes) for r in rows]


def _readable(exc: AnalysisError) -> str:
    text = str(exc).strip() or type(exc).__name__
    return f"The recording could not be analysed: {text}"


def process_request(
    factory: sessionmaker[Session],
    request_id: uuid.UUID,
    *,
    data_dir: Path,
    settings: PipelineSettings,
    owner: str,
    reclaim_owner: str | None = None,
) -> Outcome:
    """Run one delivery of ``request_id`` to its end (module docstring)."""
    claim: Claim = claim_request(
        factory, request_id, owner, lease_s=settings.lease_s,
        max_interruptions=settings.max_interruptions, reclaim_owner=reclaim_owner,
    )
    if claim.kind is not ClaimKind.claimed:
        kind = {
            ClaimKind.finished: OutcomeKind.duplicate, ClaimKind.busy_same: OutcomeKind.duplicate,
            ClaimKind.busy_other: OutcomeKind.busy, ClaimKind.gone: OutcomeKind.gone,
            ClaimKind.exhausted: OutcomeKind.exhausted,
        }[claim.kind]
        log.info("request %s: %s", request_id, claim.kind.value)
        return Outcome(kind, request_id, retry_after_s=claim.retry_after_s)
    assert claim.session_id is not None
    session_id = claim.session_id
    t0 = time.perf_counter()
    started_at = utcnow()
    with LeaseKeeper(factory, request_id, owner, settings.lease_s, settings.heartbeat_s) as keeper:
        try:
            params = AnalysisParameters.model_validate(claim.parameters or {})
            progress = ProgressWriter(factory, session_id, settings.progress_interval_s,
                                      keeper.lost)
            work = settings.work_dir
            if work is not None:
                work.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(prefix="tremor-run-", dir=work) as tmp:
                progress("decode", 0.0)
                bundle = materialise_bundle(ObjectStore(data_dir),
                                            _stored_entries(factory, session_id),
                                            Path(tmp) / "bundle")
                t1 = time.perf_counter()
                report = _analyze(bundle, params, progress)
                t2 = time.perf_counter()
            progress("store", 0.0)
            timings = {"materialise_s": t1 - t0, "analysis_s": t2 - t1}
            stored = store_run(
                factory, request_id=request_id, owner=owner, session_id=session_id,
                report=report, parameters=params.model_dump(mode="json"),
                timings_s={**timings, "before_store_s": time.perf_counter() - t0,
                           "analysis_stages_s": dict(report.timings_s)},
                started_at=started_at,
            )
        except LeaseLost as exc:
            log.error("request %s: %s; stopping without storing", request_id, exc)
            return Outcome(OutcomeKind.lease_lost, request_id, error=str(exc))
        except AnalysisError as exc:
            reason = _readable(exc)
            log.info("request %s failed: %s", request_id, reason)
            fail_request(factory, request_id, owner, session_id, reason)
            return Outcome(OutcomeKind.failed, request_id, error=reason)
        except Exception as exc:
            if is_transient(exc):
                try:
                    release_request(factory, request_id, owner, session_id)
                except Exception:  # the database may still be away: the retry reclaims
                    log.warning("request %s: release failed", request_id, exc_info=True)
                raise Transient(exc, owner) from exc
            if _is_time_limit(exc):
                reason = ("The analysis took longer than the time limit of "
                          f"{settings.soft_time_limit_s:.0f} s and was stopped.")
            else:
                log.exception("request %s: unexpected error", request_id)
                reason = (f"The analysis stopped on an internal error ({type(exc).__name__}: "
                          f"{exc}); please report it to the administrator.")
            fail_request(factory, request_id, owner, session_id, reason)
            return Outcome(OutcomeKind.failed, request_id, error=reason)
    log.info("request %s: run %d stored (%d windows) in %.1f s", request_id, stored.run_number,
             stored.n_windows, time.perf_counter() - t0)
    return Outcome(OutcomeKind.done, request_id, run_number=stored.run_number)


def _analyze(bundle: Path, params: AnalysisParameters, progress: Any) -> Report:
    from app.analysis import analyze_bundle  # heavy (OpenCV, SciPy): import when needed

    # materialise_bundle checked every file's SHA-256 while copying it out of the store
    # (the digests ingest verified against the manifest): no second pass here.
    return analyze_bundle(bundle, params, progress, verify_hashes=False)


def _is_time_limit(exc: BaseException) -> bool:
    try:
        from billiard.exceptions import SoftTimeLimitExceeded
    except ImportError:  # pragma: no cover
        return False
    return isinstance(exc, SoftTimeLimitExceeded)
