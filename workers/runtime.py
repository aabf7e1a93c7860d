"""Per-process state of a worker: database engine, settings, shutdown flag, sweeper.

The engine is created lazily in the process that uses it (a prefork child must not
reuse connections opened by its parent). The sweeper thread runs in the worker's main
process from ``worker_ready`` on: a sweep at start, then every
``TREMOR_PIPELINE_SWEEP_EVERY_S`` (no celery beat needed: every worker sweeps, and
the compare-and-set on ``enqueued_at`` makes concurrent sweeps send each request once).
:attr:`WorkerRuntime.stopping` is set on a warm shutdown (``workers.signals``): the
running analysis then releases its lease and its message is sent again.
"""
from __future__ import annotations

import logging
import os
import threading
import uuid

from celery import Celery
from sqlalchemy.orm import Session, sessionmaker

from app.core.config import Settings, get_settings
from app.core.db import make_engine, make_sessionmaker
from app.pipeline.broker import publish
from app.pipeline.config import PipelineSettings, get_pipeline_settings
from app.pipeline.delivery import DeliveryOutcome, deliver
from app.pipeline.requests import fail_unfinished, sweep
from app.store import open_store
from app.store.scratch import worker_scratch
from workers.celery_app import celery_app

log = logging.getLogger(__name__)


class WorkerRuntime:
    def __init__(self, celery: Celery, core: Settings | None = None,
                 settings: PipelineSettings | None = None):
        self.celery = celery
        self.core = core or get_settings()
        self.settings = settings or get_pipeline_settings()
        self.stopping = threading.Event()
        self._factory: sessionmaker[Session] | None = None
        self._pid = -1
        self._sweep_stop = threading.Event()
        self._sweeper: threading.Thread | None = None

    @property
    def factory(self) -> sessionmaker[Session]:
        if self._factory is None or self._pid != os.getpid():
            self._factory = make_sessionmaker(make_engine(self.core.database_url))
            self._pid = os.getpid()
        return self._factory

    def deliver(self, session_id: uuid.UUID, request_id: uuid.UUID | None, *, owner: str,
                reclaim_owner: str | None) -> DeliveryOutcome | None:
        return deliver(self.factory, session_id, request_id, store=open_store(self.core),
                       settings=self.settings, owner=owner, reclaim_owner=reclaim_owner,
                       stop=self.stopping)

    def send(self, session_id: uuid.UUID, request_id: uuid.UUID | None) -> None:
        publish(self.celery, session_id, request_id)

    def give_up(self, session_id: uuid.UUID, request_id: uuid.UUID | None,
                exc: BaseException) -> None:
        """Transient errors outlasted the retries: fail the request, if the database lets us."""
        reason = ("The service could not reach its database or message broker while "
                  f"analysing ({type(exc).__name__}); ask an administrator, then reprocess.")
        try:
            fail_unfinished(self.factory, session_id, request_id, reason)
        except Exception:  # still away: the sweep re-sends once the lease has expired
            log.warning("session %s: could not record the failure", session_id, exc_info=True)

    # -- recovery sweep -------------------------------------------------------------
    def sweep_once(self) -> int:
        return sweep(self.factory, self.send, self.settings)

    def _safe_sweep(self) -> None:
        try:
            self.sweep_once()
        except Exception:
            log.warning("recovery sweep failed", exc_info=True)

    def start_sweeper(self, every_s: float | None = None) -> None:
        every = self.settings.sweep_every_s if every_s is None else every_s
        try:  # what a killed worker of this host left in the scratch
            worker_scratch(self.settings.work_dir).sweep_leftovers()
        except OSError:
            log.warning("the worker's scratch could not be swept", exc_info=True)
        self._safe_sweep()
        if every > 0 and self._sweeper is None:
            self._sweeper = threading.Thread(target=self._loop, args=(every,), daemon=True,
                                             name="tremor-sweep")
            self._sweeper.start()

    def _loop(self, every: float) -> None:
        while not self._sweep_stop.wait(every):
            self._safe_sweep()

    def stop_sweeper(self) -> None:
        self._sweep_stop.set()


_runtime: WorkerRuntime | None = None
_lock = threading.Lock()


def runtime() -> WorkerRuntime:
    global _runtime
    with _lock:
        if _runtime is None:
            _runtime = WorkerRuntime(celery_app)
        return _runtime
