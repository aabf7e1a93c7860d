"""The service's single processing interface: ``request_processing(session_id)``.

Ingest calls :func:`request_processing` once per new session, and only after the
transaction that stored the session has committed (so a worker never looks for a row
that is not there yet, and a rolled-back upload is never processed).

Current behaviour (issue 2): the request is recorded in the ``app.processing`` log and
in :data:`REQUESTED` (this process's record, for the embedded default and the tests);
the session stays ``queued``. The processing-pipeline issue (issue 4) replaces the body
with the Celery send (``process_session.delay(session_id)``) and, in the embedded
default, the in-process worker; the signature stays.
"""
from __future__ import annotations

import logging
import threading
import uuid

logger = logging.getLogger(__name__)

REQUESTED: list[uuid.UUID] = []
"""Session ids handed over in this process, oldest first."""
_lock = threading.Lock()


def request_processing(session_id: uuid.UUID) -> None:
    """Ask for session ``session_id`` (the sessions table's UUID) to be analysed.

    Called after the session's row is committed; must be cheap and must not raise for
    a valid id (it runs in an after-commit hook, where an error cannot undo anything).
    """
    if not isinstance(session_id, uuid.UUID):
        raise ValueError(f"session_id must be a uuid.UUID, got {session_id!r}")
    with _lock:
        REQUESTED.append(session_id)
    # Issue 4: the embedded executor if this process runs one, else a Celery message
    # (TREMOR_BROKER_URL); a send that fails is logged, and the workers' recovery
    # sweep re-sends the session (it stays ``queued`` in the database).
    from app.pipeline.dispatch import hand_off

    try:
        via = hand_off(session_id)
    except Exception:
        logger.exception("session %s: hand-off failed; the recovery sweep will send it",
                         session_id)
        return
    logger.info("processing requested for session %s (%s)", session_id, via)
