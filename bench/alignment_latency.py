"""The session's clock alignment (:func:`app.analysis.session_alignment.align_session`)
on phantoms whose skeleton lags and whose tremor wanders.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/alignment_latency.py --seed-base 3000
    ... --sessions-per-latency 25 --json /tmp/latency.json    # 100 sessions
    ... --width 480 --height 270 --seed-base 4000 --sessions-per-latency 4
    ... --table /tmp/latency.json       # the table again, from saved rows

Independent sessions: session ``n`` (the ``i``-th at the ``m``-th latency, ``n = 4 i +
m``) is its own phantom, seed ``--seed-base + n``, so its shake, tremor wander, texture,
noise and frame jitter are its own; its tremor frequency, peak-to-peak and elbow distance
are :data:`CASES` ``[i mod 10]``. Phantoms: MJPEG, 14 s, the default 3 s shake at 0.5 s,
accelerometer offset 2.37 s and 40 ppm drift, a frequency wander of
±:data:`~app.analysis.phantom._params.TREMOR_FM_DEPTH_HZ` Hz and an amplitude wander of
:data:`~app.analysis.phantom._params.TREMOR_AM_RATIO` x (the magnitudes the phantom's
sources give for real tremor). Each bundle is read and aligned as the analysis does (the
forearm normal over the record; no POFF windows, so no drift: 40 ppm over 14 s moves the
clock by 0.6 ms, inside the goal), with the offset's 95 % bound applied here rather than
inside the alignment so that a refused offset's error is seen too (the rule is the
analysis's: :func:`~app.analysis.shake_alignment.offset_bound_s` against
:data:`~app.analysis.shake_alignment.MAX_OFFSET_ERROR_S`).

Per session: whether an offset is served (and if not, why), its error against the
phantom's truth, its standard error, the skeleton latency measured against the truth,
the fine NCC peak and the coarse margin. Per latency and pooled: the share aligned with
its 95 % Wilson interval, the served offsets within 5 ms, the worst and median |error|,
the refusals by reason, and how many errors lie within 1.96 standard errors (the
bound's own calibration). Goal (issue 20): >= 95 % aligned, every served offset within
5 ms; 100 % observed bounds the share at 95 % only from 73 sessions on.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.research.statistics import wilson_interval  # noqa: E402

#: (frequency Hz, peak-to-peak mm, elbow distance m): the band's low and high ends, the
#: smallest tremor the default phantom reads well and a large one, 2-4 m.
CASES = ((4.0, 1.0, 2.0), (4.0, 6.0, 4.0), (5.3, 1.0, 3.0), (5.3, 6.0, 2.0),
         (6.5, 2.0, 4.0), (6.5, 1.0, 2.0), (8.0, 2.0, 3.0), (8.0, 6.0, 4.0),
         (9.0, 1.0, 3.0), (9.0, 2.0, 2.0))


def wilson(k: int, n: int) -> tuple[float, float]:
    """Wilson's 95 % interval of ``k / n`` (:func:`app.research.statistics.wilson_interval`);
    NaN without trials."""
    ci = wilson_interval(k, n)
    return (math.nan, math.nan) if ci is None else (ci.low, ci.high)


def case(out: Path, latency_s: float, freq_hz: float, pp_mm: float, distance_m: float,
         seed: int, width: int, height: int, seconds: float) -> dict:
    from app.analysis.alignment import AlignmentNotLocked
    from app.analysis.analyze import limb_at_frames
    from app.analysis.errors import AnalysisError
    from app.analysis.geometry import forearm_normal_m
    from app.analysis.io.bundle import open_bundle
    from app.analysis.phantom import SimulationParams, simulate_bundle
    from app.analysis.phantom._params import TREMOR_AM_RATIO, TREMOR_FM_DEPTH_HZ
    from app.analysis.session_alignment import align_session
    from app.analysis.shake_alignment import MAX_OFFSET_ERROR_S, offset_bound_s

    sim = simulate_bundle(out, SimulationParams(
        seconds=seconds, width=width, height=height, freq_hz=freq_hz, peak_to_peak_mm=pp_mm,
        distance_m=distance_m, seed=seed, skeleton_lag_s=latency_s,
        tremor_fm_depth_hz=TREMOR_FM_DEPTH_HZ, tremor_am_ratio=TREMOR_AM_RATIO))
    truth = json.loads((out / "truth.json").read_text())
    row: dict = {"latency_ms": round(1e3 * latency_s, 1), "freq_hz": freq_hz, "pp_mm": pp_mm,
                 "distance_m": distance_m, "seed": seed}
    t0 = time.perf_counter()
    with open_bundle(sim.bundle_dir) as rec:
        limb = limb_at_frames(rec)
        normal = forearm_normal_m(limb.elbow_m, limb.wrist_m, limb.side)
        try:
            # the bound is applied below, so that a refused offset's error is seen too
            a, notes = align_session(rec, limb, normal, [], max_offset_error_s=math.inf)
        except (AlignmentNotLocked, AnalysisError) as exc:
            row.update(served=False, reason=str(exc), align_s=round(time.perf_counter() - t0, 2))
            return row
    assert a.offset_sd_s is not None
    bound_ok = offset_bound_s(a.offset_sd_s) <= MAX_OFFSET_ERROR_S
    row.update(served=bound_ok, align_s=round(time.perf_counter() - t0, 2),
               reason=None if bound_ok else (
                   f"95 % bound {1e3 * offset_bound_s(a.offset_sd_s):.1f} ms > "
                   f"{1e3 * MAX_OFFSET_ERROR_S:g} ms"),
               offset_error_ms=round(1e3 * (a.offset_s - truth["accelerometer"]["offset_s"]), 2),
               latency_error_ms=(None if a.skeleton_lag_s is None
                                 else round(1e3 * (a.skeleton_lag_s - latency_s), 1)),
               offset_sd_ms=None if a.offset_sd_s is None else round(1e3 * a.offset_sd_s, 2),
               ncc_peak=round(a.ncc_peak, 3),
               coarse_margin=None if a.coarse_margin is None else round(a.coarse_margin, 2),
               notes=notes)
    return row


def _line(label: str, mine: list[dict]) -> str:
    served = [r for r in mine if r["served"]]
    checked = [r for r in mine if "offset_sd_ms" in r]  # reached the bound: error known
    lo, hi = wilson(len(served), len(mine))
    errs = sorted(abs(r["offset_error_ms"]) for r in served)
    worst = errs[-1] if errs else math.nan
    med = errs[len(errs) // 2] if errs else math.nan
    within = sum(e <= 5.0 for e in errs)
    covered = sum(abs(r["offset_error_ms"]) <= 1.96 * r["offset_sd_ms"] for r in checked)
    by_bound = sum(not r["served"] for r in checked)
    worst_refused = max((abs(r["offset_error_ms"]) for r in checked if not r["served"]),
                        default=math.nan)
    return (f"| {label} | {len(mine)} | {len(served)} | {100 * lo:.0f}-{100 * hi:.0f} % "
            f"| {within} | {worst:.2f} | {med:.2f} | {len(mine) - len(checked)} | {by_bound} "
            f"({worst_refused:.2f}) | {covered} of {len(checked)} |")


def table(rows: list[dict], latencies_ms: list[float]) -> None:
    """The markdown table of ``rows``: per latency and pooled."""
    print("| skeleton latency ms | sessions | aligned | 95 % CI aligned | served within 5 ms "
          "| worst \\|offset error\\| ms | median \\|offset error\\| ms | refused: no clear match "
          "| refused: 95 % bound > 5 ms (worst error ms) | error within 1.96 sd |")
    print("|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    for latency_ms in latencies_ms:
        mine = [r for r in rows if r["latency_ms"] == round(latency_ms, 1)]
        print(_line(f"{latency_ms:g}", mine))
    print(_line("all", rows))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--latency-ms", type=float, nargs="+", default=[0.0, 67.0, 150.0, 250.0])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--seconds", type=float, default=14.0)
    ap.add_argument("--seed-base", type=int, default=1000,
                    help="session n's phantom seed is seed-base + n (another base: other sessions)")
    ap.add_argument("--sessions-per-latency", type=int, default=25,
                    help="independent sessions per latency, each its own seed")
    ap.add_argument("--json", type=Path, help="write the rows here too")
    ap.add_argument("--table", type=Path, nargs="+",
                    help="only print the table of these --json files, pooled")
    args = ap.parse_args(argv)
    if args.table:
        table([r for p in args.table for r in json.loads(p.read_text())], args.latency_ms)
        return 0
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench_alignment_latency_") as tmp:
        for i in range(args.sessions_per_latency):
            for m, latency_ms in enumerate(args.latency_ms):
                n = i * len(args.latency_ms) + m  # session n: its own seed and shake
                f, pp, d = CASES[i % len(CASES)]
                rows.append(case(Path(tmp) / f"{n}", latency_ms * 1e-3, f, pp, d,
                                 args.seed_base + n, args.width, args.height, args.seconds))
                rows[-1]["resolution"] = f"{args.width}x{args.height}"
                print(json.dumps(rows[-1]), flush=True)
    table(rows, args.latency_ms)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
