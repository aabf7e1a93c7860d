"""Pipeline fixtures: a small phantom bundle, fresh migrated databases, a Celery sender.

The PostgreSQL server and Redis come from the service fixtures (``tests/service``):
the same ``TREMOR_TEST_DATABASE_URL`` / ``TREMOR_TEST_BROKER_URL`` and the same
skip-or-fail rule (``TREMOR_REQUIRE_SERVICES=1``).
"""
from __future__ import annotations

import csv
import json
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from celery import Celery

from app.analysis.io.bundle_writer import write_manifest_hashes
from app.core.db import make_engine, make_sessionmaker

#: Small and short: 320 x 180, 8 s at 30 fps (a few hundred kB), analysed in seconds.
PHANTOM = dict(width=320, height=180, seconds=8.0, seed=7, freq_hz=5.0, peak_to_peak_mm=8.0)


@pytest.fixture(scope="session")
def phantom_bundle(phantoms) -> Path:
    """One phantom session bundle directory (with accelerometer), made once per run."""
    from app.analysis.phantom import SimulationParams

    return phantoms.get(SimulationParams(**PHANTOM)).bundle_dir


@pytest.fixture(scope="session")
def bad_bundle(phantom_bundle: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The phantom with the analysed wrist removed from ``body.csv``: a valid archive whose
    analysis must fail (no retry helps), with a reason naming the missing joint."""
    root = tmp_path_factory.mktemp("bad") / "bundle"
    shutil.copytree(phantom_bundle, root)
    manifest = json.loads((root / "manifest.json").read_text())
    body = root / manifest["kinect"]["body"]
    with open(body, newline="") as f:
        rows = list(csv.reader(f))
    joint = rows[0].index("joint")
    kept = [rows[0]] + [r for r in rows[1:] if r[joint] != "WristRight"]
    assert len(kept) < len(rows)
    with open(body, "w", newline="") as f:
        csv.writer(f).writerows(kept)
    write_manifest_hashes(root, manifest)
    return root


@pytest.fixture
def pg_url(migrated_postgres) -> str:
    """A fresh migrated PostgreSQL database for this test (workers sweep all of it)."""
    return migrated_postgres()


@pytest.fixture
def pg_factory(pg_url: str):
    engine = make_engine(pg_url)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture
def queue_name() -> str:
    return f"tremor.test.{uuid.uuid4().hex[:10]}"


@pytest.fixture
def sender(broker_url: str, queue_name: str) -> Iterator[Celery]:
    """A plain Celery client publishing to this test's queue (like the API does)."""
    client = Celery("tremor-test-sender", broker=broker_url)
    client.conf.task_default_queue = queue_name
    yield client
    import redis

    r = redis.Redis.from_url(broker_url)
    for key in (queue_name, queue_name + ".control"):
        r.delete(key)
    r.close()
    client.close()



@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def any_factory(request: pytest.FixtureRequest, tmp_path: Path):
    """A fresh migrated database on each backend (for the claim and store rules)."""
    if request.param == "sqlite":
        url = request.getfixturevalue("migrated_sqlite")(tmp_path / "tremor.db")
    else:
        url = request.getfixturevalue("migrated_postgres")()
    engine = make_engine(url)
    yield make_sessionmaker(engine)
    engine.dispose()
