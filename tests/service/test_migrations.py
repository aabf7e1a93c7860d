"""The migrations build exactly the models' schema on PostgreSQL and SQLite."""
from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from app.core.db import make_engine
from app.models import Base


def test_upgrade_head_matches_models(database_url: str) -> None:
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True})
            diff = compare_metadata(context, Base.metadata)
            tables = set(inspect(connection).get_table_names())
    finally:
        engine.dispose()
    assert diff == [], f"models and migrations differ: {diff}"
    assert {t.name for t in Base.metadata.sorted_tables} <= tables
    assert "alembic_version" in tables


def test_run_recording_facts_are_filled_from_the_stored_reports(tmp_path) -> None:
    """1400 adds analysis_runs.wrist_depth_m and video_codec and fills them from each
    run's report: down to 1300 (its parent), up again, and the columns hold the report's values."""
    from alembic import command
    from sqlalchemy import select

    from app.core.db import make_sessionmaker, session_scope
    from app.core.migrate import alembic_config, upgrade_head
    from app.models import Site
    from app.models.analysis import AnalysisRun
    from tests.research.conftest import add_analysed_session, summary
    from tests.service.support import _station, add_patient

    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade_head(url)
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    with session_scope(factory) as db:
        site = Site(name="M")
        station, _ = _station("m-1", site)
        db.add_all([site, station])
        db.flush()
        patient = add_patient(db, site, "MRN-M")
        measured = add_analysed_session(db, patient, station, [summary("poff")])
        bare = add_analysed_session(db, patient, station, [summary("poff")])
        db.get(AnalysisRun, measured.run_id).report = {
            "session": {"wrist_depth_m": 2.75, "video_codec": "mjpg"}}
    engine.dispose()
    command.downgrade(alembic_config(url), "1300")
    command.upgrade(alembic_config(url), "1400")
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            found = {run_id: (depth, codec) for run_id, depth, codec in connection.execute(
                select(AnalysisRun.id, AnalysisRun.wrist_depth_m, AnalysisRun.video_codec))}
    finally:
        engine.dispose()
    assert found == {measured.run_id: (2.75, "mjpg"), bare.run_id: (None, None)}
