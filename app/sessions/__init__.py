"""A session's life in one place: its status and how it changes, who may see it, its routes.

Modules
-------
lifecycle  ``transition``: the one writer of ``sessions.status``, under the row's lock
           (``lock``), by the table ``TRANSITIONS``; ``new_session`` (born ``queued``);
           ``record_progress`` (stage and percent while ``processing``)
scope      ``readable_sessions`` / ``visible_session``: the sessions a principal may see
endpoints  ``/api/v1/sessions/{id}``, ``.../reprocess``, ``.../runs``, ``.../report``,
           ``.../result`` (``POST /api/v1/sessions``, the upload, is ingest's)

``lifecycle`` and ``scope`` import only ``app/models`` and ``app/auth.principal`` (the
pipeline and ingest build on them); ``endpoints`` sits above the pipeline it reads.
"""
