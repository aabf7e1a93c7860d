"""A cohort export holds one batch in memory, whatever the cohort's size (PostgreSQL).

The export's own generator (the code behind ``format=csv`` / ``format=parquet``) is
drained under ``tracemalloc`` for 300 and 1,200 sessions (900 and 3,600 rows), with
the batch and fetch sizes cut to 200 rows so that both exports span several
batches: the larger export may not take 1.5 times the memory of the smaller (an
export that held every row took about 3 times). Throughput and the
10,000-session run over HTTP are in ``bench/research_export.py``.
"""
from __future__ import annotations

import tracemalloc

import pytest

from app.core.db import make_engine, make_sessionmaker, session_scope
from app.research import service
from app.research.export import csv_chunks, parquet_chunks
from app.research.pseudonym import date_shift_days, patient_pseudonym, session_ref, site_code
from app.research.schemas import CohortFilters
from tests.research.bulk import insert_synthetic_cohort

KEY = b"k" * 40


def _peak_bytes(factory, write) -> tuple[int, int]:
    for cached in (patient_pseudonym, site_code, session_ref, date_shift_days):
        cached.cache_clear()  # every export starts with the same (empty) caches
    tracemalloc.start()
    try:
        size = 0
        with session_scope(factory) as db:
            for chunk in write(service.cohort_rows(db, KEY, CohortFilters())):
                size += len(chunk)
        return tracemalloc.get_traced_memory()[1], size
    finally:
        tracemalloc.stop()


@pytest.mark.postgres
@pytest.mark.slow  # 5.3 s on the idle machine (fast tier: under 1 s a test)
def test_export_memory_does_not_grow_with_the_cohort(throwaway_postgres, monkeypatch) -> None:
    from app.core.migrate import upgrade_head
    from app.research import export, repository

    monkeypatch.setattr(export, "BATCH_ROWS", 200)
    monkeypatch.setattr(repository, "YIELD_PER", 200)
    url = throwaway_postgres()
    upgrade_head(url)
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    try:
        insert_synthetic_cohort(engine, 300, seed=1)
        for write in (csv_chunks, parquet_chunks):  # first use: imports, compiled statements
            _peak_bytes(factory, write)
        small = {w.__name__: _peak_bytes(factory, w) for w in (csv_chunks, parquet_chunks)}
        insert_synthetic_cohort(engine, 900, seed=2)  # 1,200 sessions in all
        large = {w.__name__: _peak_bytes(factory, w) for w in (csv_chunks, parquet_chunks)}
    finally:
        engine.dispose()
    for name in small:
        (small_peak, small_size), (large_peak, large_size) = small[name], large[name]
        assert large_size > 3.5 * small_size, name  # four times the rows went out
        # holding the whole cohort costs about 3 times as much here (checked by hand)
        assert large_peak < 1.5 * small_peak, (name, small[name], large[name])
