"""Counting a plain tar's entries before extraction: ``count_members`` against ``tarfile``.

The ingest refuses a tar with more than ``ArchiveLimits.max_entries`` entries before it
extracts anything (``app/ingest/archive.py``). ``app/ingest/tarcount.py`` counts them by
reading one 512-byte header per entry and stopping past the limit; the standard library
can count too, by iterating a ``tarfile.TarFile`` and stopping at the same point (it
seeks past each member's data on a file, but builds a ``TarInfo`` per entry and keeps
every one in ``TarFile.members``). This prints, per archive, the time and the peak
Python allocation of each way, and checks that both give the same count.

    .venv/bin/python bench/tarcount.py [--entries 1000 20001 200000] [--repeat 3]

The archives: N entries, every tenth with a 120-character name (a pax header before
it), every hundredth with 1 KiB of data, the rest empty; written once into a temporary
folder.
"""
from __future__ import annotations

import argparse
import io
import os
import tarfile
import tempfile
import time
import tracemalloc
from pathlib import Path

from app.ingest.archive import ArchiveLimits
from app.ingest.tarcount import count_members


def _write_tar(path: Path, entries: int) -> None:
    data = os.urandom(1024)
    with tarfile.open(path, "w", format=tarfile.PAX_FORMAT) as tf:
        for i in range(entries):
            name = f"d/{i:07d}" + ("-" + "n" * 120 if i % 10 == 0 else "") + ".bin"
            info = tarfile.TarInfo(name)
            body = data if i % 100 == 0 else b""
            info.size = len(body)
            tf.addfile(info, io.BytesIO(body))


def _count_tarcount(path: Path, limit: int) -> int | None:
    fd = os.open(path, os.O_RDONLY)
    try:
        return count_members(fd, limit)
    finally:
        os.close(fd)


def _count_tarfile(path: Path, limit: int) -> int:
    count = 0
    with tarfile.open(path, "r:") as tf:
        for _ in tf:
            count += 1
            if count > limit:
                break
    return count


def _measure(fn, path: Path, limit: int, repeat: int) -> tuple[float, float, int | None]:
    """(best seconds over ``repeat``, peak MiB of Python allocations, the count)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        count = fn(path, limit)
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn(path, limit)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return best, peak / 2**20, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--entries", type=int, nargs="+", default=[1000, 20_001, 200_000])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    limit = ArchiveLimits().max_entries
    print(f"limit max_entries = {limit}")
    print("| entries | archive MiB | count_members s | peak MiB | tarfile s | peak MiB | "
          "counts | ratio (tarfile / count_members) |")
    print("|---:|---:|---:|---:|---:|---:|---|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.entries:
            path = Path(tmp) / f"{n}.tar"
            _write_tar(path, n)
            t_ours, m_ours, c_ours = _measure(_count_tarcount, path, limit, args.repeat)
            t_lib, m_lib, c_lib = _measure(_count_tarfile, path, limit, args.repeat)
            same = "same" if c_ours == c_lib else f"DIFFER {c_ours} vs {c_lib}"
            print(f"| {n} | {path.stat().st_size / 2**20:.1f} | {t_ours:.4f} | {m_ours:.2f} | "
                  f"{t_lib:.4f} | {m_lib:.2f} | {same} ({c_ours}) | {t_lib / t_ours:.1f} |")
            path.unlink()


if __name__ == "__main__":
    main()
