"""A worker process's CPU use: one thread per library pool, the science stack loaded
before the first session (:mod:`workers.compute`)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.pipeline.helpers import REPO_DIR
from workers.compute import ONE_THREAD, one_thread_environment


def test_one_thread_environment_keeps_what_the_operator_set() -> None:
    environ = {"OMP_NUM_THREADS": "4", "PATH": "/usr/bin"}
    added = one_thread_environment(environ)
    assert "OMP_NUM_THREADS" not in added
    assert environ["OMP_NUM_THREADS"] == "4"
    assert sorted(added) == sorted(set(ONE_THREAD) - {"OMP_NUM_THREADS"})
    assert environ["OPENBLAS_NUM_THREADS"] == "1"
    assert environ["OPENCV_FOR_THREADS_NUM"] == "1"
    assert environ["PATH"] == "/usr/bin"


_PREPARED_ANALYSIS = """
import json, os, sys
from workers.compute import one_thread_environment, prepare_analysis_process
one_thread_environment(os.environ)
prepare_analysis_process()
heavy = ("numpy", "scipy", "cv2", "simplejpeg", "sklearn")
before = {m for m in sys.modules if m.split(".")[0] in heavy}
from app.analysis import analyze_bundle
analyze_bundle(sys.argv[1], verify_hashes=False)
import cv2, threadpoolctl
print(json.dumps({
    "imported_by_analysis": sorted({m for m in sys.modules if m.split(".")[0] in heavy}
                                   - before),
    "opencv_threads": cv2.getNumThreads(),
    "blas_threads": [p["num_threads"] for p in threadpoolctl.threadpool_info()],
}))
"""


@pytest.mark.slow
def test_a_prepared_process_analyses_on_one_thread_with_nothing_left_to_import(
        phantom_bundle: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ONE_THREAD}
    out = subprocess.run([sys.executable, "-c", _PREPARED_ANALYSIS, str(phantom_bundle)],
                         env=env, cwd=REPO_DIR, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen["imported_by_analysis"] == []
    assert seen["opencv_threads"] == 1
    assert seen["blas_threads"] and set(seen["blas_threads"]) == {1}
