"""The Celery application of the pipeline: broker Redis, no result backend.

Both sides build it here from settings passed in: the API and the sweep publish
``process_session`` messages with it (:func:`client`), and ``workers/`` runs its
tasks on it. PostgreSQL is the source of truth for status and results, so nothing
is kept in a result backend. Each reliability setting says why it is set; together
with the lease in ``processing_requests`` they give: a session is analysed again
after any crash, never twice at once, and stored once.
"""
from __future__ import annotations

import uuid
from collections.abc import Sequence
from functools import lru_cache
from typing import TYPE_CHECKING

from app.pipeline.config import PipelineSettings, get_pipeline_settings

if TYPE_CHECKING:
    from celery import Celery

TASK_PROCESS_SESSION = "tremor.process_session"


def make_celery(broker_url: str, pipeline: PipelineSettings,
                include: Sequence[str] = ()) -> Celery:
    """A Celery application on ``broker_url`` configured for long, leased analyses.

    Celery is imported here: the API holds it only once it enqueues an analysis."""
    from celery import Celery

    app = Celery("tremor", broker=broker_url, include=list(include))
    app.conf.update(
        # No result backend: the database holds every status and result.
        result_backend=None,
        task_ignore_result=True,
        task_serializer="json",
        accept_content=["json"],
        # Acknowledge a message only when the task has finished, so a worker that dies
        # mid-session leaves the message to be delivered again (the lease prevents a
        # second concurrent analysis; unique(request_id) a second stored run).
        task_acks_late=True,
        # A worker child killed by the OS (OOM, hard time limit, kill -9) rejects its
        # message back to the queue instead of acknowledging it as done.
        task_reject_on_worker_lost=True,
        # Reserve one message at a time: an analysis takes minutes, and prefetched
        # messages would wait behind it instead of going to an idle worker.
        worker_prefetch_multiplier=1,
        # Redis re-delivers an unacknowledged message after the visibility timeout: it
        # must exceed the longest task (the hard limit), or a running analysis would be
        # handed to a second worker while still running.
        broker_transport_options={"visibility_timeout": pipeline.visibility_timeout_s},
        # The soft limit raises SoftTimeLimitExceeded in the task (the session fails with
        # a reason); the hard limit kills a child that ignores it.
        task_soft_time_limit=pipeline.soft_time_limit_s,
        task_time_limit=pipeline.hard_time_limit_s,
        # Long analyses and short control tasks on separate queues.
        task_default_queue=pipeline.control_queue,
        task_routes={TASK_PROCESS_SESSION: {"queue": pipeline.analysis_queue}},
        # Keep reconnecting to a broker that went away (Redis restart) instead of exiting;
        # the recovery sweep re-sends what an emptied broker lost.
        broker_connection_retry=True,
        broker_connection_retry_on_startup=True,
        broker_connection_max_retries=None,
        # On a broker connection loss let the running analysis finish: its result goes
        # to the database; a re-delivered copy then finds the request done.
        worker_cancel_long_running_tasks_on_connection_loss=False,
        # Publishing retries when the broker blips (the ingest hand-off, the sweep).
        task_publish_retry=True,
        task_publish_retry_policy={"max_retries": 5, "interval_start": 0.2,
                                   "interval_step": 0.5, "interval_max": 3.0},
        # Long CPU work: recycle children now and then (OpenCV/NumPy memory fragmentation).
        worker_max_tasks_per_child=50,
    )
    return app


@lru_cache(maxsize=4)
def client(broker_url: str) -> Celery:
    """The publishing client of this process for ``broker_url`` (one per URL)."""
    return make_celery(broker_url, get_pipeline_settings())


def publish(app: Celery, session_id: uuid.UUID, request_id: uuid.UUID | None) -> None:
    """Publish one ``process_session`` message to the analysis queue."""
    kwargs = {"request_id": str(request_id)} if request_id else {}
    app.send_task(TASK_PROCESS_SESSION, args=[str(session_id)], kwargs=kwargs,
                  queue=app.conf.task_routes[TASK_PROCESS_SESSION]["queue"])
