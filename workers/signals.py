"""Worker lifecycle: a fresh engine and the science stack loaded per child, the recovery
sweeper in the main process, and a warm shutdown that interrupts the running analysis
so its lease is released.

Celery's warm shutdown (SIGTERM) waits for the running task; an analysis takes
minutes, longer than a service manager waits before SIGKILL, which would leave the
session "processing" until its lease expires. So the shutdown sets the runtime's
``stopping`` flag: the analysis stops at its next progress step, releases its lease
and its message is published again (``workers.tasks``). With the prefork pool the
task runs in a child, where SIGTERM raises ``SystemExit`` (billiard's handler): the
main process forwards the shutdown to its children, and the delivery releases the
lease on its way out (the message goes back by ``task_reject_on_worker_lost``, and
the released request is also sent by the next sweep).
"""
from __future__ import annotations

import os
import signal

from billiard import process as billiard_process
from celery.signals import worker_process_init, worker_ready, worker_shutdown, worker_shutting_down

from workers.compute import prepare_analysis_process
from workers.runtime import runtime

#: ``tremor worker --sweep-every`` sets this for the worker's main process.
SWEEP_EVERY_ENV = "TREMOR_PIPELINE_SWEEP_EVERY_S"


@worker_process_init.connect
def _fresh_engine(**_: object) -> None:
    runtime()  # the engine is made lazily per pid; nothing inherited is reused
    prepare_analysis_process()  # before the child's first message (workers.compute)


@worker_ready.connect
def _start_sweeper(**_: object) -> None:
    every = os.environ.get(SWEEP_EVERY_ENV)
    runtime().start_sweeper(float(every) if every else None)


@worker_shutting_down.connect
def _interrupt_running(how: str = "Warm", **_: object) -> None:
    """Warm shutdown: stop the running analysis here (solo or threads pool) and in
    every prefork child."""
    runtime().stopping.set()
    if how != "Warm":
        return
    for child in billiard_process.active_children():
        if child.pid:
            os.kill(child.pid, signal.SIGTERM)


@worker_shutdown.connect
def _stop_sweeper(**_: object) -> None:
    runtime().stop_sweeper()
