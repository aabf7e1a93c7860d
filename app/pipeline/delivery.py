"""One delivery of a processing message, top to bottom: :func:`deliver`.

Both executors run it (the Celery task in ``workers/tasks.py`` and the in-process
thread pool of :mod:`app.pipeline.inprocess`): the same code path whether the clinic
has one machine or many. A delivery resolves its request, claims it
(:meth:`app.pipeline.run.Run.claim`), materialises the stored bundle, analyses it
with progress, and ends the run: stored, failed with a reason, or released. It
returns a :class:`DeliveryOutcome` for every expected ending and raises only transient
errors (database or broker connection, wrapped in :class:`Transient`), which the
executor retries with :func:`backoff_s`.
"""
from __future__ import annotations

import enum
import logging
import os
import random
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.exc import DBAPIError, DisconnectionError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from sqlalchemy.orm import Session, sessionmaker

from app.analysis.errors import AnalysisError
from app.analysis.report import AnalysisParameters, Report
from app.core.db import session_scope
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import ensure_upload_request
from app.pipeline.run import ClaimKind, Interrupted, LeaseLost, Run
from app.store import ObjectStore, StoreUnavailable
from app.store.scratch import worker_scratch

log = logging.getLogger(__name__)


class OutcomeKind(enum.StrEnum):
    done = "done"
    failed = "failed"
    duplicate = "duplicate"        # finished already, or running elsewhere: dropped
    busy = "busy"                  # another request of the session runs: try later
    gone = "gone"
    exhausted = "exhausted"        # redelivery cap reached: failed
    lease_lost = "lease_lost"      # someone else took over: this attempt stored nothing
    interrupted = "interrupted"    # the executor shut down: lease released, send again


_REFUSED = {ClaimKind.finished: OutcomeKind.duplicate, ClaimKind.busy_same: OutcomeKind.duplicate,
            ClaimKind.busy_other: OutcomeKind.busy, ClaimKind.gone: OutcomeKind.gone,
            ClaimKind.exhausted: OutcomeKind.exhausted}


@dataclass(frozen=True)
class DeliveryOutcome:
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


def deliver(
    factory: sessionmaker[Session],
    session_id: uuid.UUID,
    request_id: uuid.UUID | None,
    *,
    store: ObjectStore,
    settings: PipelineSettings,
    owner: str,
    reclaim_owner: str | None = None,
    stop: threading.Event | None = None,
) -> DeliveryOutcome | None:
    """Run one delivery to its end (module docstring); ``None``: the session is gone.

    ``request_id`` ``None`` means the session's upload request (found or created, so
    a repeated delivery finds the same request). ``stop`` is the executor's shutdown
    flag: when it is set the run releases its lease unfinished; so does a process
that exits mid-run (``SystemExit``, how a Celery prefork child meets SIGTERM).
    """
    if request_id is None:
        with session_scope(factory) as db:
            request_id = ensure_upload_request(db, session_id)
        if request_id is None:
            log.warning("session %s no longer exists; message dropped", session_id)
            return None
    run = Run.claim(factory, request_id, owner, settings, reclaim_owner=reclaim_owner, stop=stop)
    if not run.held:
        log.info("request %s: %s", request_id, run.verdict.kind.value)
        return DeliveryOutcome(_REFUSED[run.verdict.kind], request_id,
                       retry_after_s=run.verdict.retry_after_s)
    with run:
        try:
            return _analyse_and_store(run, store)
        except LeaseLost as exc:
            log.error("request %s: %s; stopping without storing", request_id, exc)
            return DeliveryOutcome(OutcomeKind.lease_lost, request_id, error=str(exc))
        except Interrupted as exc:
            log.warning("request %s: %s; lease released", request_id, exc)
            run.release(unsent=True)
            return DeliveryOutcome(OutcomeKind.interrupted, request_id, error=str(exc))
        except SystemExit:  # a pool process told to exit (SIGTERM): give the lease back
            log.warning("request %s: process exiting; lease released", request_id)
            run.release(unsent=True)
            raise
        except AnalysisError as exc:
            reason = ("The recording could not be analysed: "
                      f"{str(exc).strip() or type(exc).__name__}")
            log.info("request %s failed: %s", request_id, reason)
            run.fail(reason)
            return DeliveryOutcome(OutcomeKind.failed, request_id, error=reason)
        except Exception as exc:
            if is_transient(exc):
                _release_quietly(run)
                raise Transient(exc, owner) from exc
            reason = _unexpected_reason(exc, settings)
            run.fail(reason)
            return DeliveryOutcome(OutcomeKind.failed, request_id, error=reason)


def _analyse_and_store(run: Run, store: ObjectStore) -> DeliveryOutcome:
    t0 = time.perf_counter()
    params = AnalysisParameters.model_validate(run.verdict.parameters or {})
    # In this process's own scratch folder: what a killed worker leaves is swept at the
    # next start (app.store.scratch).
    scratch = worker_scratch(run.settings.work_dir)
    tmp = scratch.new_dir("run-")
    try:
        run.progress("decode", 0.0)
        bundle = run.materialise(store, tmp / "bundle")
        t1 = time.perf_counter()
        report = _analyse(bundle, params, run)
        t2 = time.perf_counter()
    finally:
        scratch.remove(tmp)
    run.progress("store", 0.0)
    stored = run.store(report, params.model_dump(mode="json"), {
        "materialise_s": t1 - t0, "analysis_s": t2 - t1,
        "before_store_s": time.perf_counter() - t0,
        "analysis_stages_s": dict(report.timings_s),
    })
    log.info("request %s: run %d stored (%d windows) in %.1f s", run.request_id,
             stored.run_number, stored.n_windows, time.perf_counter() - t0)
    return DeliveryOutcome(OutcomeKind.done, run.request_id, run_number=stored.run_number)


def _analyse(bundle: Path, params: AnalysisParameters, run: Run) -> Report:
    from app.analysis import analyze_bundle  # heavy (OpenCV, SciPy): import when needed

    # materialise checked every file's SHA-256 while copying it out of the store (the
    # digests ingest verified against the manifest): no second pass here.
    return analyze_bundle(bundle, params, run.progress, verify_hashes=False)


def _release_quietly(run: Run) -> None:
    try:
        run.release()
    except Exception:  # the database may still be away: the retry reclaims
        log.warning("request %s: release failed", run.request_id, exc_info=True)


def _unexpected_reason(exc: Exception, settings: PipelineSettings) -> str:
    if _is_time_limit(exc):
        return ("The analysis took longer than the time limit of "
                f"{settings.soft_time_limit_s:.0f} s and was stopped.")
    log.error("unexpected error in an analysis", exc_info=exc)
    return (f"The analysis stopped on an internal error ({type(exc).__name__}: {exc}); "
            "please report it to the administrator.")


def _is_time_limit(exc: BaseException) -> bool:
    from billiard.exceptions import SoftTimeLimitExceeded

    return isinstance(exc, SoftTimeLimitExceeded)


def is_transient(exc: BaseException) -> bool:
    """Database, broker or object store connection trouble: worth retrying with backoff."""
    import kombu.exceptions
    import redis.exceptions

    if isinstance(exc, Transient | OperationalError | DisconnectionError | PoolTimeout
                  | StoreUnavailable):
        return True
    if isinstance(exc, DBAPIError) and exc.connection_invalidated:
        return True
    return isinstance(exc, redis.exceptions.ConnectionError | redis.exceptions.TimeoutError
                      | kombu.exceptions.OperationalError | ConnectionError)


def backoff_s(retries: int, settings: PipelineSettings) -> float:
    """Exponential backoff with full jitter: uniform in [0, min(cap, base * 2**retries)]
    (jitter spreads the retries of many workers after a shared outage)."""
    return random.uniform(0.0, min(settings.retry_backoff_max_s,
                                   settings.retry_backoff_s * (2 ** retries)))


def attempt_owner(tag: str) -> str:
    """A lease owner naming the host, the process and this attempt."""
    return f"{socket.gethostname()}:{os.getpid()}/{tag}/{uuid.uuid4().hex[:8]}"
