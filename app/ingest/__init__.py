"""Session ingest: receive a bundle archive, validate all of it, store it once.

Modules
-------
archive   streaming archive safety checks and extraction (zip, tar, tar.gz)
storage   content-addressed object store under ``TREMOR_DATA_DIR``
streaming request bodies to disk in bounded buffers (multipart splitter, threaded sink)
tarstream SHA-256 of tar members while the archive arrives (the walker)
spool     the one-request upload's sparse spool and direct-to-disk member files
service   ``ingest_bundle``: duplicate rule, validation, one transaction, after-commit hand-off
endpoints ``POST /api/v1/sessions`` (streamed multipart) and ``GET /api/v1/sessions/{id}``
tus       the tus 1.0.0 resumable upload server under ``/api/v1/uploads/``
"""
