"""How a worker process uses the CPU: one analysis at a time, on one thread.

A worker is one process per core: ``tremor worker`` starts as many pool processes as
the host has CPUs (``--concurrency``), or one ``--pool solo`` process is started per
core. Sessions are independent, so processes side by side keep every core busy; the
libraries' own thread pools (OpenBLAS or OpenMP under NumPy and SciPy, OpenCV's
``parallel_for_`` pool, FFmpeg's decoder threads) would only put more threads on the
same cores, competing with the other workers' analyses and spinning while they wait.
On the pipeline phantom OpenCV's default pool took 1.77 CPU s per analysis against
1.3 on one thread, and OpenBLAS's 7.8 CPU s for a process's first analysis against
5.0, each in about the same wall time (``docs/benchmarks.md``, "Workers across
hosts").

:func:`one_thread_environment` must run before NumPy or OpenCV is imported (the pools
are sized when the libraries load); the prefork children inherit it.
:func:`prepare_analysis_process` runs in the process that will analyse, before it
takes a message, so that the first session does not also pay for the imports.
"""
from __future__ import annotations

import importlib
from collections.abc import MutableMapping

#: Each library's thread-count variable, and the one-thread value the worker gives it.
ONE_THREAD: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
    "OPENCV_FFMPEG_CAPTURE_OPTIONS": "threads;1",
}

#: What an analysis imports on first use (:mod:`app.analysis.lazy_module` bindings and
#: the modules behind :mod:`app.analysis`'s lazy names).
ANALYSIS_MODULES: tuple[str, ...] = (
    "app.analysis.analyze",
    "app.analysis.io.bundle",
    "cv2",
    "scipy.integrate",
    "scipy.interpolate",
    "scipy.optimize",
    "scipy.signal",
    "scipy.spatial.transform",
    "scipy.special",
    "scipy.stats",
)


def one_thread_environment(environ: MutableMapping[str, str]) -> list[str]:
    """Give every library thread pool one thread in ``environ``, except where the
    operator has set the variable already; returns the names that were set."""
    added = [name for name in ONE_THREAD if name not in environ]
    for name in added:
        environ[name] = ONE_THREAD[name]
    return added


def prepare_analysis_process() -> None:
    """Import the science stack now, in the process that will run the analyses."""
    for name in ANALYSIS_MODULES:
        importlib.import_module(name)
    from app.analysis.io.jpeg_band import simplejpeg_module

    simplejpeg_module()  # optional: the band decoder falls back to OpenCV without it
