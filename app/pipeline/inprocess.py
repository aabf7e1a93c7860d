"""The in-process executor: the same deliveries in a thread pool, no broker.

Used when ``TREMOR_BROKER_URL`` is not set (the embedded default ``tremor serve``
with SQLite). It keeps the guarantees of the Celery path that do not depend on a
broker: the claim and lease (a second process on the same database cannot analyse the
same session at once), one transaction per stored run, retries with backoff and
jitter for transient errors, and a sweep at start and every ``sweep_every_s`` that
finds what a stopped process left queued (messages live only in memory here, so the
sweep is what survives a restart). :meth:`InProcessExecutor.shutdown` interrupts a
running analysis and releases its lease, so another process takes it up at once.
"""
from __future__ import annotations

import logging
import threading
import uuid
from concurrent.futures import Future, ThreadPoolExecutor

from sqlalchemy.orm import Session, sessionmaker

from app.core.db import make_engine, make_sessionmaker
from app.pipeline import handoff
from app.pipeline.config import PipelineSettings
from app.pipeline.delivery import (
    DeliveryOutcome,
    OutcomeKind,
    Transient,
    attempt_owner,
    backoff_s,
    deliver,
    is_transient,
)
from app.pipeline.requests import sweep
from app.store import ObjectStore

log = logging.getLogger(__name__)


class InProcessExecutor:
    """Runs deliveries in ``settings.embedded_threads`` threads of this process."""

    def __init__(self, factory: sessionmaker[Session], store: ObjectStore,
                 settings: PipelineSettings):
        self.factory, self.store, self.settings = factory, store, settings
        self._pool = ThreadPoolExecutor(max_workers=settings.embedded_threads,
                                        thread_name_prefix="tremor-pipeline")
        self._stop = threading.Event()
        self._sweeper: threading.Thread | None = None

    # -- sending ------------------------------------------------------------------
    def send(self, session_id: uuid.UUID, request_id: uuid.UUID | None = None
             ) -> Future[DeliveryOutcome | None]:
        """Queue one delivery (the in-process counterpart of a Celery message)."""
        return self._pool.submit(self._deliver, session_id, request_id)

    def _deliver(self, session_id: uuid.UUID, request_id: uuid.UUID | None
                 ) -> DeliveryOutcome | None:
        reclaim: str | None = None
        retries = 0
        while not self._stop.is_set():
            try:
                outcome = deliver(self.factory, session_id, request_id, store=self.store,
                                  settings=self.settings,
                                  owner=attempt_owner(f"embedded-{retries}"),
                                  reclaim_owner=reclaim, stop=self._stop)
            except Exception as exc:
                if not is_transient(exc) or retries >= self.settings.max_retries:
                    log.exception("session %s: giving up after %d retries", session_id, retries)
                    return None
                reclaim = exc.owner if isinstance(exc, Transient) else None
                delay = backoff_s(retries, self.settings)
                retries += 1
                log.warning("session %s: transient error (%s); retry %d in %.1f s",
                            session_id, exc, retries, delay)
                self._stop.wait(delay)
                continue
            if outcome is not None and outcome.kind is OutcomeKind.busy:
                self._stop.wait(max(outcome.retry_after_s, 0.5))
                request_id = outcome.request_id
                continue
            return outcome
        return None

    # -- sweeping -----------------------------------------------------------------
    def sweep_once(self) -> int:
        return sweep(self.factory, self.send, self.settings)

    def start(self) -> InProcessExecutor:
        """Sweep now, then every ``sweep_every_s`` in a daemon thread.

        The first sweep re-sends every pending request and queued session at once,
        whatever its age: without a broker the requests of this database were sent to
        an in-process executor, and at this start none is running but this one, so
        waiting ``requeue_after_s`` for a message that died with the last process only
        delays the analysis (a second sender would be harmless: the claim lets one
        delivery work at a time)."""
        self._safe_sweep(at_start=True)
        if self.settings.sweep_every_s > 0:
            self._sweeper = threading.Thread(target=self._sweep_loop, daemon=True,
                                             name="tremor-sweep")
            self._sweeper.start()
        return self

    def _safe_sweep(self, at_start: bool = False) -> None:
        try:
            if at_start:
                sweep(self.factory, self.send,
                      self.settings.model_copy(update={"requeue_after_s": 0}))
            else:
                self.sweep_once()
        except Exception:
            log.warning("sweep failed", exc_info=True)

    def _sweep_loop(self) -> None:
        while not self._stop.wait(self.settings.sweep_every_s):
            self._safe_sweep()

    def shutdown(self, wait: bool = True) -> None:
        """Stop: queued deliveries are dropped (the sweep finds them again), a running
        one releases its lease at its next progress step (``wait``: wait for that)."""
        self._stop.set()
        self._pool.shutdown(wait=wait, cancel_futures=True)
        if self._sweeper is not None:
            self._sweeper.join(timeout=5)
        if handoff.installed() is self:
            handoff.install(None)


def start_inprocess(database_url: str, store: ObjectStore,
                    settings: PipelineSettings) -> InProcessExecutor:
    """Build, install and start the executor for ``tremor serve`` without a broker."""
    executor = InProcessExecutor(make_sessionmaker(make_engine(database_url)), store, settings)
    handoff.install(executor)
    return executor.start()
