"""Celery workers: thin tasks that take an id, re-fetch, and call a service in ``app``."""
