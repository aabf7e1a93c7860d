"""A session's status changes only through :func:`app.sessions.lifecycle.transition`,
under the row's lock, by the table; and the stage it shows moves forward only."""
from __future__ import annotations

import itertools
import threading
import time
import uuid
from pathlib import Path

import pytest

from app.core.db import make_engine, make_sessionmaker, session_scope
from app.core.migrate import upgrade_head
from app.models import SessionStatus
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import ensure_upload_request
from app.pipeline.run import Run
from app.pipeline.stages import pipeline_stages
from app.sessions.lifecycle import TRANSITIONS, IllegalTransition, lock, transition
from app.store import LocalStore
from tests.pipeline.helpers import bare_session, make_clinic, session_state, store_session

Q, P, D, F = (SessionStatus.queued, SessionStatus.processing, SessionStatus.done,
              SessionStatus.failed)
#: A legal way from ``queued`` to each status (through the table itself).
ROUTE = {Q: [], P: [P], D: [P, D], F: [P, F]}


def _walk(factory, session_id: uuid.UUID, statuses: list[SessionStatus]) -> None:
    for status in statuses:
        with session_scope(factory) as db:
            assert transition(db, session_id, status)


def test_every_change_is_in_the_table_or_refused(any_factory):
    clinic = make_clinic(any_factory)
    refused = []
    for before, after in itertools.product(SessionStatus, repeat=2):
        sid = bare_session(any_factory, clinic)
        _walk(any_factory, sid, ROUTE[before])
        try:
            with session_scope(any_factory) as db:
                transition(db, sid, after, error="why" if after is F else None)
        except IllegalTransition as exc:
            assert (exc.before, exc.after) == (before, after)
            assert session_state(any_factory, sid)[0] is before, "a refused change changes nothing"
            refused.append((before, after))
            continue
        assert (before, after) in TRANSITIONS
        status, error, _, _ = session_state(any_factory, sid)
        assert status is after and error == ("why" if after is F else None)
    # A run ends a session once: a second ending needs a claim in between.
    assert refused == [(D, D), (F, D)]
    assert set(TRANSITIONS) == set(itertools.product(SessionStatus, repeat=2)) - set(refused)


def test_no_such_session_changes_nothing(any_factory):
    with session_scope(any_factory) as db:
        assert lock(db, uuid.uuid4()) is None
        assert transition(db, uuid.uuid4(), P) is False


def test_a_change_waits_for_the_lock_of_another_transaction(any_factory):
    """The lock alone (a read: no write of the row yet) holds back another transaction's
    change of the session until the lock's transaction ends."""
    sid = bare_session(any_factory, make_clinic(any_factory))
    changed = threading.Event()

    def claim() -> None:
        with session_scope(any_factory) as db:
            transition(db, sid, P, stage="decode", progress_pct=0.0)
        changed.set()

    with session_scope(any_factory) as db:
        assert lock(db, sid) is Q
        other = threading.Thread(target=claim)
        other.start()
        time.sleep(0.5)
        assert not changed.is_set(), "the second transaction did not wait for the lock"
    other.join(timeout=30)
    assert changed.is_set()
    assert session_state(any_factory, sid)[:4] == (P, None, "decode", 0.0)


@pytest.fixture
def sqlite_factory(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'tremor.db'}"
    upgrade_head(url)
    engine = make_engine(url)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.mark.slow  # one analysis of the phantom, the stored stage read at every step
def test_the_stored_stage_moves_forward_only(sqlite_factory, phantom_bundle, tmp_path):
    """Every stage the session row shows while the phantom is analysed, in the order of
    :func:`~app.pipeline.stages.pipeline_stages`, none shown twice: the bundle's decoding
    first, then the optical flow and the spectra, the store last."""
    from app.analysis import analyze_bundle

    factory = sqlite_factory
    sid = store_session(factory, tmp_path / "data", phantom_bundle, make_clinic(factory))
    with session_scope(factory) as db:
        request_id = ensure_upload_request(db, sid)
    run = Run.claim(factory, request_id, f"test/{uuid.uuid4().hex}",
                    PipelineSettings(progress_interval_s=0))
    assert run.held
    shown: list[str | None] = [session_state(factory, sid)[2]]

    def progress(stage: str, fraction: float) -> None:
        run.progress(stage, fraction)
        stored = session_state(factory, sid)[2]
        if stored != shown[-1]:
            shown.append(stored)

    with run:
        progress("decode", 0.0)
        bundle = run.materialise(LocalStore(tmp_path / "data"), tmp_path / "bundle")
        report = analyze_bundle(bundle, progress=progress, verify_hashes=False)
        progress("store", 0.0)
        run.store(report, report.parameters.model_dump(mode="json"), {})
    order = [s.name for s in pipeline_stages()]
    assert shown == sorted(set(shown), key=order.index), shown
    assert shown[:3] == ["decode", "flow", "spectra"] and shown[-1] == "store"
    assert session_state(factory, sid)[:3] == (D, None, None)
