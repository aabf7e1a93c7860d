"""Worker lifecycle: a fresh engine per child, the recovery sweeper in the main process."""
from __future__ import annotations

import os

from celery.signals import worker_process_init, worker_ready, worker_shutdown

from workers.runtime import runtime

#: ``tremor worker --sweep-every`` sets this for the worker's main process.
SWEEP_EVERY_ENV = "TREMOR_PIPELINE_SWEEP_EVERY_S"


@worker_process_init.connect
def _fresh_engine(**_: object) -> None:
    runtime()  # the engine is made lazily per pid; nothing inherited is reused


@worker_ready.connect
def _start_sweeper(**_: object) -> None:
    every = os.environ.get(SWEEP_EVERY_ENV)
    runtime().start_sweeper(float(every) if every else None)


@worker_shutdown.connect
def _stop_sweeper(**_: object) -> None:
    runtime().stop_sweeper()
