"""Real worker processes on the real Redis and PostgreSQL: crashes, losses, duplicates.

Each test has its own database and its own queue; "the middle of a session" is the
test hook of :mod:`app.pipeline.hooks` (a pause at a stage until a file appears),
so nothing depends on timing. Workers run ``tremor worker --pool solo``.
"""
from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
import redis
from sqlalchemy import create_engine, func, select, text

from app.core.db import session_scope
from app.models import SessionStatus
from app.models.analysis import AnalysisRun, AnalysisWindow, SessionSummary
from app.store.scratch import is_process_lock
from tests.pipeline.helpers import (
    WorkerProcess,
    free_port,
    make_clinic,
    requests_of,
    run_count,
    send,
    session_state,
    store_session,
    wait_for,
    wait_terminal,
    worker_env,
)

pytestmark = [pytest.mark.postgres, pytest.mark.redis, pytest.mark.slow]


@pytest.fixture
def workers(tmp_path: Path):
    started: list[WorkerProcess] = []

    def start(env: dict[str, str], name: str, pool: str = "solo") -> WorkerProcess:
        w = WorkerProcess(env, tmp_path / f"{name}-{len(started)}.log", name=name, pool=pool)
        started.append(w)
        return w

    start.all = started  # type: ignore[attr-defined]
    yield start
    for w in started:
        if w.proc.poll() is None:
            w.kill_children()
        w.stop()


def _logs(started) -> str:
    return "\n".join(f"--- {w.log_path.name}\n{w.log()[-4000:]}" for w in started)


def _reached(pause_dir: Path, stage: str, timeout_s: float, started) -> dict:
    marker = pause_dir / f"{stage}.reached"
    wait_for(lambda: marker.exists() and marker.stat().st_size > 0, timeout_s,
             f"a worker to reach {stage}", lambda: _logs(started))
    return json.loads(marker.read_text())


def test_kill_9_mid_session_then_done_with_exactly_one_run(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, tmp_path, workers):
    data_dir, pause = tmp_path / "data", tmp_path / "pause"
    pause.mkdir()
    sid = store_session(pg_factory, data_dir, phantom_bundle, make_clinic(pg_factory))
    env = worker_env(database_url=pg_url, broker_url=broker_url, data_dir=data_dir,
                     queue=queue_name, pause_at="flow", pause_dir=pause)
    first = workers(env, "first")
    send(sender, queue_name, sid)
    _reached(pause, "flow", 90, workers.all)
    status, _, stage, pct = session_state(pg_factory, sid)
    assert (status, stage) == (SessionStatus.processing, "flow") and 0 < pct < 60

    first.kill9()  # mid-session: the message stays unacknowledged, the lease stops renewing
    workers(env, "second")  # the pause is one-shot: this one runs through
    states = wait_terminal(pg_factory, [sid], 120, lambda: _logs(workers.all))
    assert states[sid][0] is SessionStatus.done, states
    assert run_count(pg_factory, sid) == 1
    (req,) = requests_of(pg_factory, sid)
    assert req.interruptions == 1 and req.claims == 2


def test_worker_hosts_on_s3_kill_9_mid_session_then_done_with_exactly_one_run(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, tmp_path, workers,
        s3_server):
    """Workers as hosts of their own (a private tmpfs for their data and work folders, in
    a mount namespace each) that share only the broker, the database and the S3 bucket:
    the first is killed mid-analysis, the second fetches the bundle from the bucket and
    finishes; exactly one run, and nothing left in either worker's folder."""
    import os
    import uuid

    from app.store.s3 import S3Store
    from tests.s3server import ACCESS_KEY, SECRET_KEY

    if os.geteuid() != 0:
        pytest.skip("unshare -m and mount need root")
    prefix = f"workers-{uuid.uuid4().hex[:8]}"
    store = S3Store("tremor", prefix, endpoint_url=s3_server.endpoint,
                    access_key_id=ACCESS_KEY, secret_access_key=SECRET_KEY)
    pause = tmp_path / "pause"  # the test's own control channel, not the service's state
    pause.mkdir()
    sid = store_session(pg_factory, store, phantom_bundle, make_clinic(pg_factory))
    s3_env = {f"TREMOR_{k.upper()}": v for k, v in s3_server.settings_env("tremor", prefix).items()}

    def host_env(host: Path) -> dict[str, str]:
        return worker_env(database_url=pg_url, broker_url=broker_url, data_dir=host,
                          queue=queue_name, pause_at="flow", pause_dir=pause,
                          work_dir=str(host / "work")) | s3_env

    hosts = [tmp_path / "host-1", tmp_path / "host-2"]
    first = WorkerProcess(host_env(hosts[0]), tmp_path / "host-1.log", name="first",
                          private_dir=hosts[0])
    workers.all.append(first)  # type: ignore[attr-defined]
    send(sender, queue_name, sid)
    _reached(pause, "flow", 120, workers.all)
    first.kill9()
    second = WorkerProcess(host_env(hosts[1]), tmp_path / "host-2.log", name="second",
                           private_dir=hosts[1])
    workers.all.append(second)  # type: ignore[attr-defined]
    states = wait_terminal(pg_factory, [sid], 180, lambda: _logs(workers.all))
    assert states[sid][0] is SessionStatus.done, states
    assert run_count(pg_factory, sid) == 1
    (req,) = requests_of(pg_factory, sid)
    assert req.interruptions == 1 and req.claims == 2
    # the finished analysis left nothing in the surviving host's private folder (seen
    # through its own mount namespace), and nothing leaked into the shared disk
    inside = Path(f"/proc/{second.proc.pid}/root") / hosts[1].relative_to("/")
    assert inside.is_dir()
    assert [p for p in inside.rglob("*") if p.is_file() and not is_process_lock(p)] == []
    second.stop()
    assert [list(h.iterdir()) for h in hosts] == [[], []]


def test_redis_restarted_empty_with_sessions_queued_all_end_done(
        pg_url, pg_factory, queue_name, phantom_bundle, tmp_path, workers):
    port = free_port()
    url = f"redis://127.0.0.1:{port}/0"

    def start_redis() -> subprocess.Popen:
        proc = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1",
                                 "--save", "", "--appendonly", "no"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        client = redis.Redis.from_url(url)
        wait_for(lambda: _pings(client), 10, "redis-server to start")
        return proc

    data_dir, pause = tmp_path / "data", tmp_path / "pause"
    pause.mkdir()
    clinic = make_clinic(pg_factory)
    sids = [store_session(pg_factory, data_dir, phantom_bundle, clinic) for _ in range(3)]
    server = start_redis()
    try:
        from celery import Celery

        client = Celery("sender", broker=url)
        for sid in sids:
            send(client, queue_name, sid)
        client.close()
        workers(worker_env(database_url=pg_url, broker_url=url, data_dir=data_dir,
                           queue=queue_name, pause_at="flow", pause_dir=pause), "w")
        _reached(pause, "flow", 90, workers.all)

        first_run_id = redis.Redis.from_url(url).info("server")["run_id"]
        server.kill()  # restarted empty: the two queued messages are gone
        server.wait(timeout=10)
        server = start_redis()
        # A new server process without persistence (--save "", no AOF) starts empty.
        # Its queue length cannot be read here without a race: the sweep may already
        # have re-sent the lost messages to it.
        assert redis.Redis.from_url(url).info("server")["run_id"] != first_run_id
        (pause / "flow.go").touch()
        states = wait_terminal(pg_factory, sids, 180, lambda: _logs(workers.all))
    finally:
        server.kill()
        server.wait(timeout=10)
    assert all(s[0] is SessionStatus.done for s in states.values()), states
    assert [run_count(pg_factory, sid) for sid in sids] == [1, 1, 1]


def _pings(client: redis.Redis) -> bool:
    try:
        return bool(client.ping())
    except redis.exceptions.ConnectionError:
        return False


def test_postgres_connection_dropped_while_storing_is_retried_with_no_partial_run(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, tmp_path, workers):
    data_dir, pause = tmp_path / "data", tmp_path / "pause"
    pause.mkdir()
    sid = store_session(pg_factory, data_dir, phantom_bundle, make_clinic(pg_factory))
    workers(worker_env(database_url=pg_url, broker_url=broker_url, data_dir=data_dir,
                       queue=queue_name, pause_at="store", pause_dir=pause), "w")
    send(sender, queue_name, sid)
    at_store = _reached(pause, "store", 120, workers.all)
    assert at_store["db_pid"], "the hook names the storing transaction's backend"

    observer = create_engine(pg_url)
    try:
        with observer.connect() as c:
            # The run, windows and summaries are written but not committed: invisible.
            for table in ("analysis_runs", "analysis_windows", "session_summaries"):
                assert c.execute(text(f"SELECT count(*) FROM {table}")).scalar_one() == 0
            killed = c.execute(text("SELECT pg_terminate_backend(:pid)"),
                               {"pid": at_store["db_pid"]}).scalar_one()
            assert killed
    finally:
        observer.dispose()
    (pause / "store.go").touch()
    states = wait_terminal(pg_factory, [sid], 120, lambda: _logs(workers.all))
    assert states[sid][0] is SessionStatus.done, states
    log = "".join(w.log() for w in workers.all)
    assert "transient error (OperationalError" in log and "retry 1" in log
    with session_scope(pg_factory) as db:
        run = db.scalar(select(AnalysisRun).where(AnalysisRun.session_id == sid))
        n_windows = db.scalar(select(func.count()).select_from(AnalysisWindow)
                              .where(AnalysisWindow.run_id == run.id))
        n_summaries = db.scalar(select(func.count()).select_from(SessionSummary))
    report = run.report
    expected = sum(len(report["methods"][m]["windows"]) for m in report["methods"]
                   if report["methods"][m] is not None)
    assert run_count(pg_factory, sid) == 1
    assert n_windows == expected > 0
    assert n_summaries == sum(1 for m in report["methods"].values() if m is not None)
    (req,) = requests_of(pg_factory, sid)
    assert req.claims == 2 and req.interruptions == 0


def test_the_same_message_delivered_twice_gives_one_run(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, tmp_path, workers):
    data_dir, pause = tmp_path / "data", tmp_path / "pause"
    pause.mkdir()
    sid = store_session(pg_factory, data_dir, phantom_bundle, make_clinic(pg_factory))
    env = worker_env(database_url=pg_url, broker_url=broker_url, data_dir=data_dir,
                     queue=queue_name, pause_at="flow", pause_dir=pause)
    workers(env, "a")
    send(sender, queue_name, sid, task_id="same-message")
    _reached(pause, "flow", 90, workers.all)
    (req,) = requests_of(pg_factory, sid)
    b = workers(env, "b")
    send(sender, queue_name, sid, task_id="same-message")  # the duplicate, while A works
    wait_for(lambda: f"request {req.id}: busy_same" in b.log(), 60,
             "the duplicate to be received and dropped", lambda: _logs(workers.all))
    (pause / "flow.go").touch()
    wait_terminal(pg_factory, [sid], 120, lambda: _logs(workers.all))
    send(sender, queue_name, sid, task_id="same-message")  # and once more, after it finished
    wait_for(lambda: f"request {req.id}: finished" in _logs(workers.all), 60,
             "the late duplicate to be dropped", lambda: _logs(workers.all))
    assert session_state(pg_factory, sid)[0] is SessionStatus.done
    assert run_count(pg_factory, sid) == 1
    (req,) = requests_of(pg_factory, sid)
    assert req.claims == 1


def test_a_bundle_that_fails_analysis_is_failed_with_a_reason_and_others_go_on(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, bad_bundle,
        tmp_path, workers):
    data_dir = tmp_path / "data"
    clinic = make_clinic(pg_factory)
    bad = store_session(pg_factory, data_dir, bad_bundle, clinic)
    good = [store_session(pg_factory, data_dir, phantom_bundle, clinic) for _ in range(2)]
    workers(worker_env(database_url=pg_url, broker_url=broker_url, data_dir=data_dir,
                       queue=queue_name), "w")
    for sid in [good[0], bad, good[1]]:
        send(sender, queue_name, sid)
    states = wait_terminal(pg_factory, [bad, *good], 180, lambda: _logs(workers.all))
    status, error, _, _ = states[bad]
    assert status is SessionStatus.failed
    assert error.startswith("The recording could not be analysed:") and "Wrist" in error
    assert all(states[sid][0] is SessionStatus.done for sid in good)
    assert run_count(pg_factory, bad) == 0
    (req,) = requests_of(pg_factory, bad)
    assert req.claims == 1, "invalid data is not retried"


def test_soft_time_limit_fails_the_session_with_the_limit_in_words(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, tmp_path, workers):
    """Prefork pool (time limits need it): the analysis is held at flow past the soft
    limit; the task stops and the session fails, not retried."""
    data_dir, pause = tmp_path / "data", tmp_path / "pause"
    pause.mkdir()
    sid = store_session(pg_factory, data_dir, phantom_bundle, make_clinic(pg_factory))
    workers(worker_env(database_url=pg_url, broker_url=broker_url, data_dir=data_dir,
                       queue=queue_name, pause_at="flow", pause_dir=pause,
                       soft_time_limit_s="4", hard_time_limit_s="30"), "w", pool="prefork")
    send(sender, queue_name, sid)
    states = wait_terminal(pg_factory, [sid], 120, lambda: _logs(workers.all))
    status, error, _, _ = states[sid]
    assert status is SessionStatus.failed
    assert error == "The analysis took longer than the time limit of 4 s and was stopped."
    assert run_count(pg_factory, sid) == 0
    (req,) = requests_of(pg_factory, sid)
    assert req.claims == 1 and req.state.value == "failed"


@pytest.mark.parametrize("pool", ["solo", "prefork"])
def test_sigterm_mid_session_releases_the_lease_and_another_worker_takes_it_at_once(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, tmp_path, workers,
        pool):
    """A clean stop (SIGTERM: Celery's warm shutdown) in the middle of the flow stage: the
    session goes back to ``queued`` with its lease released at once, instead of showing
    "processing" until the lease expires, and another worker analyses it without an
    interruption counted. The lease (60 s) and the requeue delay (600 s) are far longer
    than the test allows, so only the release can explain a prompt second run."""
    data_dir, pause = tmp_path / "data", tmp_path / "pause"
    pause.mkdir()
    sid = store_session(pg_factory, data_dir, phantom_bundle, make_clinic(pg_factory))
    env = worker_env(database_url=pg_url, broker_url=broker_url, data_dir=data_dir,
                     queue=queue_name, pause_at="flow", pause_dir=pause, lease_s="60",
                     requeue_after_s="600")
    first = workers(env, "first", pool=pool)
    send(sender, queue_name, sid)
    _reached(pause, "flow", 90, workers.all)
    assert session_state(pg_factory, sid)[:3] == (SessionStatus.processing, None, "flow")

    first.proc.send_signal(signal.SIGTERM)
    (pause / "flow.go").touch()
    first.proc.wait(timeout=30)  # a warm shutdown that does not wait for the analysis
    assert session_state(pg_factory, sid) == (SessionStatus.queued, None, None, None), \
        _logs(workers.all)
    (req,) = requests_of(pg_factory, sid)
    assert (req.state.value, req.lease_owner, req.lease_expires_at) == ("pending", None, None)

    workers(env, "second", pool=pool)
    states = wait_terminal(pg_factory, [sid], 40, lambda: _logs(workers.all))
    assert states[sid][0] is SessionStatus.done, states
    assert run_count(pg_factory, sid) == 1
    (req,) = requests_of(pg_factory, sid)
    assert (req.claims, req.interruptions) == (2, 0)
