"""Database engine and sessions (SQLAlchemy 2, PostgreSQL via psycopg 3, or SQLite).

A unit of work is one transaction: :func:`session_scope` (and the API's
:func:`get_db` dependency built on it) commits when the block succeeds and rolls
back when it raises. Services flush, never commit.

Work that must happen only if the transaction commits (enqueueing a job whose
worker will re-read the row) is registered with :func:`after_commit`; it is dropped
on rollback. Clean-up that must happen only on rollback (removing files written
for rows that are not kept) goes to :func:`after_rollback`. :func:`after_transaction`
runs either way (e.g. recording a refused access in its own transaction).
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, cast

from fastapi import Request
from sqlalchemy import CursorResult, Engine, Executable, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger(__name__)

Hook = Callable[[], Any]
_AFTER_COMMIT = "tremor.after_commit"
_AFTER_ROLLBACK = "tremor.after_rollback"
_AFTER_TRANSACTION = "tremor.after_transaction"


def make_engine(url: str, **kwargs: Any) -> Engine:
    """An engine for ``url``; SQLite gets foreign keys, WAL, a busy timeout and real
    transactions (savepoints that roll back)."""
    if url.startswith("sqlite"):
        connect_args = {"check_same_thread": False, "timeout": 30}
        engine = create_engine(url, connect_args=connect_args, **kwargs)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
            # Let SQLAlchemy, not the sqlite3 module, delimit transactions; otherwise
            # SAVEPOINT/RELEASE can commit early (SQLAlchemy's documented pysqlite recipe).
            dbapi_connection.isolation_level = None
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA journal_mode=WAL")
            # WAL: durable at checkpoints, never corrupt
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(connection: Any) -> None:
            # IMMEDIATE takes the write lock up front, so a transaction that reads and
            # then writes (every audited read does) waits for the busy timeout instead
            # of failing with "database is locked" when another connection wrote in
            # between (a deferred BEGIN cannot upgrade its snapshot). SQLite is the
            # embedded single-machine default: serialised transactions are acceptable.
            connection.exec_driver_sql("BEGIN IMMEDIATE")

        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(url, **kwargs)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (responses are built after it)."""
    return sessionmaker(bind=engine, expire_on_commit=False, autoflush=True)


def rows_changed(session: Session, statement: Executable) -> int:
    """Execute an ``INSERT``/``UPDATE``/``DELETE`` and return how many rows it changed."""
    return cast("CursorResult[Any]", session.execute(statement)).rowcount


def after_commit(session: Session, hook: Hook) -> None:
    """Run ``hook()`` once the session's transaction has committed; dropped on rollback."""
    session.info.setdefault(_AFTER_COMMIT, []).append(hook)


def after_rollback(session: Session, hook: Hook) -> None:
    """Run ``hook()`` if the session's transaction is rolled back; dropped on commit."""
    session.info.setdefault(_AFTER_ROLLBACK, []).append(hook)


def awaits_rollback(session: Session) -> bool:
    """Whether a hook waits for this session's rollback: its transaction made something
    outside the database (objects in the store) that a rollback must discard. A fault
    injected at commit can single out such a transaction with it."""
    return bool(session.info.get(_AFTER_ROLLBACK))


def after_transaction(session: Session, hook: Hook) -> None:
    """Run ``hook()`` after the transaction ends, committed or rolled back."""
    session.info.setdefault(_AFTER_TRANSACTION, []).append(hook)


def write_after_transaction(session: Session, *rows: Any) -> None:
    """Insert ``rows`` in a transaction of their own once ``session``'s has ended.

    For records that must survive the rollback of the request that made them (a
    refused access, a failed sign-in).
    """
    factory = sessionmaker(bind=session.get_bind(), expire_on_commit=False)

    def write() -> None:
        with session_scope(factory) as own:
            own.add_all(rows)

    after_transaction(session, write)


def _run_hooks(session: Session, run: str) -> None:
    hooks: list[Hook] = session.info.pop(run, []) + session.info.pop(_AFTER_TRANSACTION, [])
    for key in (_AFTER_COMMIT, _AFTER_ROLLBACK):
        session.info.pop(key, None)
    for hook in hooks:
        try:
            hook()
        except Exception:  # a hook must not turn a finished transaction into an error
            log.exception("post-transaction hook %r failed", hook)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """One transaction: commit on success (then after-commit hooks), rollback on error."""
    session = factory()
    try:
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            _run_hooks(session, _AFTER_ROLLBACK)
            raise
        _run_hooks(session, _AFTER_COMMIT)
    finally:
        session.close()


def get_db(request: Request) -> Iterator[Session]:
    """FastAPI dependency: the request's session, committed before the response is sent.

    Use it through :data:`app.api.deps.SessionDep`, which declares it with
    ``scope="function"`` so the commit (and a commit failure) happens before the
    client is answered.
    """
    with session_scope(request.app.state.sessionmaker) as session:
        yield session
