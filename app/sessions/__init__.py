"""A session's life in one place: its status and how it changes.

Modules
-------
lifecycle  ``transition``: the one writer of ``sessions.status``, under the row's lock
           (``lock``), by the table ``TRANSITIONS``; ``new_session`` (born ``queued``);
           ``record_progress`` (stage and percent while ``processing``)

``lifecycle`` imports only ``app/models`` and ``app/core`` (the pipeline and ingest build
on it).
"""
