"""Unit of work: commit on success with after-commit hooks, rollback drops them."""
from __future__ import annotations

import pytest
from fastapi import APIRouter, FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.api.deps import SessionDep
from app.core.db import after_commit, after_rollback, after_transaction, session_scope
from app.core.errors import Conflict
from app.models import Site

# On SQLite as well as PostgreSQL (tests/conftest.py): commit, rollback and hooks on each engine's
# transactions.
pytestmark = pytest.mark.both_databases


def test_hooks_follow_the_outcome(app: FastAPI, clean_db) -> None:
    calls: list[str] = []
    with session_scope(app.state.sessionmaker) as db:
        db.add(Site(name="kept"))
        after_commit(db, lambda: calls.append("commit"))
        after_rollback(db, lambda: calls.append("rollback"))
        after_transaction(db, lambda: calls.append("either"))
        assert calls == []  # nothing runs before the commit
    assert calls == ["commit", "either"]

    calls.clear()
    with pytest.raises(RuntimeError), session_scope(app.state.sessionmaker) as db:
        db.add(Site(name="dropped"))
        after_commit(db, lambda: calls.append("commit"))
        after_rollback(db, lambda: calls.append("rollback"))
        raise RuntimeError("boom")
    assert calls == ["rollback"]
    with session_scope(app.state.sessionmaker) as db:
        assert db.scalars(select(Site.name)).all() == ["kept"]


def test_a_failing_hook_does_not_undo_the_commit(app: FastAPI, clean_db) -> None:
    def bad() -> None:
        raise RuntimeError("broker down")

    with session_scope(app.state.sessionmaker) as db:
        db.add(Site(name="kept"))
        after_commit(db, bad)
    with session_scope(app.state.sessionmaker) as db:
        assert db.scalar(select(func.count(Site.id))) == 1


def test_request_commits_before_answering_and_rolls_back_on_error(app: FastAPI, clean_db) -> None:
    seen_by_hook: list[int] = []
    router = APIRouter()

    @router.post("/_test/ok")
    def ok(db: SessionDep) -> dict:
        db.add(Site(name="from request"))

        def count_committed() -> None:
            with session_scope(app.state.sessionmaker) as other:
                seen_by_hook.append(other.scalar(select(func.count(Site.id))))

        after_commit(db, count_committed)
        return {}

    @router.post("/_test/fail")
    def fail(db: SessionDep) -> dict:
        db.add(Site(name="half-way"))
        db.flush()
        raise Conflict("something clashed")

    test_app = FastAPI()
    test_app.state.settings = app.state.settings
    test_app.state.engine = app.state.engine
    test_app.state.sessionmaker = app.state.sessionmaker
    from app.core.errors import install_error_handlers

    install_error_handlers(test_app)
    test_app.include_router(router)
    with TestClient(test_app) as client:
        assert client.post("/_test/ok").status_code == 200
        assert seen_by_hook == [1]  # the hook saw the committed row
        response = client.post("/_test/fail")
    assert response.status_code == 409
    assert response.headers["content-type"] == "application/problem+json"
    with session_scope(app.state.sessionmaker) as db:
        assert db.scalars(select(Site.name)).all() == ["from request"]


def test_a_commit_failure_reaches_the_client(app: FastAPI, clean_db) -> None:
    """The commit happens before the answer: a failing commit is a 500, not a false 200."""
    with session_scope(app.state.sessionmaker) as db:
        db.add(Site(name="taken"))
    router = APIRouter()

    @router.post("/_test/late-conflict")
    def late_conflict(db: SessionDep) -> dict:
        db.add(Site(name="taken"))  # not flushed: the unique violation fires at commit
        return {"ok": True}

    test_app = FastAPI()
    test_app.state.sessionmaker = app.state.sessionmaker
    from app.core.errors import install_error_handlers

    install_error_handlers(test_app)
    test_app.include_router(router)
    with TestClient(test_app, raise_server_exceptions=False) as client:
        response = client.post("/_test/late-conflict")
    assert response.status_code == 500
    assert response.headers["content-type"] == "application/problem+json"
