"""Test hooks: make "the middle of a session" deterministic for the crash tests.

NOT behaviour. Both variables are unset in every deployment; when unset,
:func:`pause_point` returns at once.

``TREMOR_PIPELINE_TEST_PAUSE_AT``
    A stage name (``decode``, ``flow``, ... ``store``). The first worker process to
    reach that stage creates ``<dir>/<stage>.reached`` (atomically, so exactly one
    process pauses, once), writes ``{"pid": ..., "db_pid": ...}`` into it and waits
    until ``<dir>/<stage>.go`` exists. The test meanwhile kills the worker, drops its
    database connection (``db_pid`` is the PostgreSQL backend of the storing
    transaction at the ``store`` stage), or inspects what other connections see.
``TREMOR_PIPELINE_TEST_PAUSE_DIR``
    The folder of those files.
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

log = logging.getLogger(__name__)

PAUSE_AT_ENV = "TREMOR_PIPELINE_TEST_PAUSE_AT"
PAUSE_DIR_ENV = "TREMOR_PIPELINE_TEST_PAUSE_DIR"
#: A paused worker gives up waiting after this long (a forgotten test must not hang CI).
MAX_PAUSE_S = 120.0


def pause_point(stage: str, db_pid: int | None = None) -> None:
    """Pause here once if the test hook names ``stage`` (see the module docstring)."""
    if os.environ.get(PAUSE_AT_ENV) != stage or not os.environ.get(PAUSE_DIR_ENV):
        return
    folder = Path(os.environ[PAUSE_DIR_ENV])
    reached = folder / f"{stage}.reached"
    try:
        fd = os.open(reached, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return  # someone already paused here: one-shot
    with os.fdopen(fd, "w") as f:
        json.dump({"pid": os.getpid(), "db_pid": db_pid}, f)
    log.warning("TEST HOOK: paused at stage %s (pid %d) until %s.go", stage, os.getpid(), stage)
    go = folder / f"{stage}.go"
    deadline = time.monotonic() + MAX_PAUSE_S
    while not go.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
