"""Contactless tremor measurement service.

``app.analysis`` is the pure science (no web, database or worker imports);
the rest of ``app`` is the clinical service built on it.
"""
