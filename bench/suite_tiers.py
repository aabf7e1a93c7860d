"""The test suite's tiers: collection, the fast tier, and optionally the whole CI.

Each step runs as a child process; the table gives its wall time, the CPU seconds of
the step's process tree (user + system, from ``getrusage(RUSAGE_CHILDREN)``; the
PostgreSQL and Redis servers' own CPU is not in it), the 1-minute load average before
and after (``os.getloadavg``, as ``uptime`` prints it) and pytest's closing line.
On a shared machine the wall time depends on the load; the CPU seconds much less.

Goals (issue "A suite in tiers"): collection <= 15 s, ``scripts/test -m "not slow"``
<= 120 s on an idle 2-core machine, the whole CI (``bash .ci/run`` on a fresh clone)
<= 10 minutes.

Usage (from the repository root, with the test environment of docs/testing.md)::

    nice -n 10 .venv/bin/python bench/suite_tiers.py                 # collection, fast tier
    nice -n 10 .venv/bin/python bench/suite_tiers.py --workers 2     # the fast tier on -n 2
    nice -n 10 .venv/bin/python bench/suite_tiers.py --ci            # + .ci/run on a clone
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Step:
    name: str
    wall_s: float
    cpu_s: float
    load_before: float
    load_after: float
    returncode: int
    closing: str


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _closing_line(output: str) -> str:
    """pytest's last summary line (``N passed ... in S``), or the output's last line."""
    lines = [line.strip() for line in output.splitlines() if line.strip()]
    for line in reversed(lines):
        if " in " in line and any(word in line for word in ("passed", "failed", "collected",
                                                             "error")):
            return line.strip("= ")
    return lines[-1] if lines else ""


def run_step(name: str, command: list[str], cwd: Path, log_dir: Path) -> Step:
    load_before = os.getloadavg()[0]
    cpu_before = _children_cpu_s()
    start = time.monotonic()
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, check=False)
    wall_s = time.monotonic() - start
    cpu_s = _children_cpu_s() - cpu_before
    (log_dir / f"{name.replace(' ', '_')}.log").write_text(done.stdout + done.stderr)
    return Step(name, wall_s, cpu_s, load_before, os.getloadavg()[0], done.returncode,
                _closing_line(done.stdout + done.stderr))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=0,
                        help="pytest-xdist processes for the fast tier (0: serial)")
    parser.add_argument("--ci", action="store_true",
                        help="also run bash .ci/run on a fresh clone of HEAD")
    args = parser.parse_args()
    log_dir = Path(tempfile.mkdtemp(prefix="suite_tiers_"))
    parallel = ["-n", str(args.workers)] if args.workers else []
    steps = [
        run_step("collection", ["scripts/test", "--collect-only", "-q"], REPO, log_dir),
        run_step("fast tier", ["scripts/test", "-q", "-m", "not slow", *parallel], REPO,
                 log_dir),
    ]
    if args.ci:
        clone = log_dir / "clone"
        subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
        steps.append(run_step("whole CI", ["bash", ".ci/run"], clone, log_dir))
    print(f"logs: {log_dir}", file=sys.stderr)
    print("| step | wall (s) | CPU (s) | load before / after | exit | pytest |")
    print("|---|---:|---:|---|---:|---|")
    for s in steps:
        print(f"| {s.name} | {s.wall_s:.0f} | {s.cpu_s:.0f} | {s.load_before:.1f} / "
              f"{s.load_after:.1f} | {s.returncode} | {s.closing} |")
    return max(s.returncode for s in steps)


if __name__ == "__main__":
    sys.exit(main())
