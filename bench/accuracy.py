"""Accuracy of POFF, the Kinect baseline, the green marker and the camera + IMU fusion on
the phantom grid, condition by condition beside the thesis's Table 6.1, and POFF's
amplitude through each station codec.

    nice -n 10 .venv/bin/python bench/accuracy.py             # default grid (small)
    nice -n 10 .venv/bin/python bench/accuracy.py --full      # every cell (hours)
    nice -n 10 .venv/bin/python bench/accuracy.py --flow dis farneback   # compare flows

A cell is one phantom (``app.analysis.phantom``, 1080p, ``--seconds`` long, a voluntary
shake at 0.5-3.5 s, then the tremor at a frequency drawn in 3.5-7.5 Hz from the cell's
seed, a 35 mm green marker taped near the wrist, ``--marker``, and the wrist IMU with its
gyroscope, the phantom's default, which the fusion reads) analysed with the default
parameters (4 s windows, 2 s hop, ``roi``) and each requested flow. Dimensions:

* condition: Table 6.1's rows: stretched arm (t-shirt), vertical arm, limb touching the
  body (both in a t-shirt), sleeve and jacket (both stretched);
* distance of the elbow: 2, 3, 4 m;
* amplitude (peak amplitude of the fundamental, mm): 0.5, 1, 2, 4, 8, 15;
* codec: MJPEG q95 (the phantom's default), MPEG-4 part 2 (OpenCV's writer at its
  default quality, as a station writing with OpenCV gets it), H.264 CRF 18 and CRF 12.

The default run: every condition at 2 and 4 m with 2 and 8 mm in MJPEG (20 cells), and the
codec check (stretched arm and sleeve at 2, 3, 4 m with 1 mm, the weakest sub-pixel motion
of the default run, in MJPEG, MPEG-4 and H.264 CRF 18 and 12: 24 cells). ``--full`` runs
conditions x distances x amplitudes x codecs.

Figures per method: the frequency MAE (Hz) over *every* stationary window after the shake
(flags ignored, as Table 6.1 reports estimates) and over the *usable* ones (with counts),
and POFF's, the marker's and the fusion's summary amplitude against the truth (mean
absolute relative error; cells within the goal ``10 % + 0.1 mm``). The truth is the
phantom's own tremor, where the thesis had the accelerometer. The codec table gives
POFF's summary amplitude over the truth: median and range over the cells. Phantoms are
cached under ``--cache`` and reused.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

AMPLITUDES_MM = (0.5, 1.0, 2.0, 4.0, 8.0, 15.0)
DISTANCES_M = (2.0, 3.0, 4.0)
#: Table 6.1's conditions: (pose, clothing) of the phantom.
CONDITIONS = {"stretched arm": ("outstretched", "t-shirt"),
              "vertical arm": ("vertical", "t-shirt"),
              "limb touching": ("limb_touching", "t-shirt"),
              "sleeve": ("outstretched", "sleeve"),
              "jacket": ("outstretched", "jacket")}
CODECS = {"MJPEG q95": {"codec": "mjpg"},
          "MPEG-4 (OpenCV default)": {"codec": "mp4v"},
          "H.264 CRF 18": {"codec": "h264", "h264_crf": 18},
          "H.264 CRF 12": {"codec": "h264", "h264_crf": 12}}
METHODS = ("poff", "kinect", "marker", "fusion")

#: Table 6.1 of the thesis (/work/shared/seeds/000_b5c877c9dfdeae3f.txt): mean absolute
#: frequency error (Hz) of the Kinect, POFF and the marker, the accelerometer as truth.
TABLE_6_1 = {
    ("amplitude", "< 5 mm"): (0.51, 0.057, 0.061),
    ("amplitude", "5-10 mm"): (0.415, 0.095, 0.037),
    ("amplitude", "> 10 mm"): (0.032, 0.031, 0.045),
    ("distance", "2 m"): (0.485, 0.051, 0.087),
    ("distance", "3 m"): (0.461, 0.068, 0.049),
    ("distance", "4 m"): (0.313, 0.056, 0.069),
    ("pose", "stretched arm"): (0.405, 0.063, 0.05),
    ("pose", "vertical arm"): (0.557, 0.15, 0.126),
    ("pose", "limb touching"): (0.668, 0.138, 0.073),
    ("clothing", "t-shirt"): (0.485, 0.051, 0.087),
    ("clothing", "sleeve"): (0.461, 0.068, 0.049),
    ("clothing", "jacket"): (0.313, 0.056, 0.069),
    ("combined", "amplitude < 10 mm"): (0.4612, 0.0775, 0.0688),
}


def _amp_bin(amplitude_mm: float) -> str:
    return "< 5 mm" if amplitude_mm < 5 else "5-10 mm" if amplitude_mm <= 10 else "> 10 mm"


def _cell_seed(amplitude_mm: float, distance_m: float, condition: str) -> int:
    """One seed per scene (the codecs of a cell share it: same scene, same tremor)."""
    return zlib.crc32(f"{amplitude_mm}|{distance_m}|{condition}".encode())


def _params(amplitude_mm: float, **kw):
    """Phantom parameters for a tremor of peak amplitude ``amplitude_mm`` (the grid's
    axis: half the phantom's ``peak_to_peak_mm``)."""
    from app.analysis.phantom import SimulationParams

    return SimulationParams(peak_to_peak_mm=2.0 * amplitude_mm, **kw)


def _summary_amplitude_mm(summary) -> float | None:
    """The summary's peak amplitude: half its ``peak_to_peak_mm``."""
    return None if summary.peak_to_peak_mm is None else summary.peak_to_peak_mm / 2.0


def _truth_amplitude_mm(truth: dict) -> float:
    return float(truth["peak_to_peak_mm"]) / 2.0


def _phantom(cache: Path, cell: dict, seconds: float) -> tuple[Path, dict]:
    from app.analysis.phantom import simulate_bundle

    amp, dist, cond, codec = cell["amplitude_mm"], cell["distance_m"], cell["condition"], \
        cell["codec"]
    seed = _cell_seed(amp, dist, cond)
    freq_hz = round(float(np.random.default_rng(seed).uniform(3.5, 7.5)), 3)
    pose, clothing = CONDITIONS[cond]
    slug = "".join(ch if ch.isalnum() else "-" for ch in f"{cond}_{codec}")
    tag = f"{slug}_{amp:g}mm_{dist:g}m_{seconds:g}s_marker"
    out = cache / f"grid_{tag}"
    if not (out / "truth.json").is_file():
        simulate_bundle(out, _params(amp, distance_m=dist, pose=pose, clothing=clothing,
                                     seconds=seconds, freq_hz=freq_hz, seed=seed,
                                     marker=True, **CODECS[codec]))
    return out / "bundle", json.loads((out / "truth.json").read_text())


def _method_row(cell: dict, flow: str, name: str, method, truth: dict) -> dict:
    f_true = truth["frequency_hz"]
    shake_end_s = float((truth.get("shake") or {}).get("end_s", -1.0))
    analysed = [w for w in method.windows if w.dominant_frequency_hz is not None
                and w.start_s >= shake_end_s
                and not any("not stationary" in r for r in w.quality.reasons)]
    usable = [w for w in analysed if w.usable]
    return dict(cell, flow=flow, method=name, missing=False, truth_hz=f_true,
                truth_mm=_truth_amplitude_mm(truth),
                err_usable_hz=[abs(w.dominant_frequency_hz - f_true) for w in usable],
                err_all_hz=[abs(w.dominant_frequency_hz - f_true) for w in analysed],
                n_analysed=len(analysed), n_usable=len(usable),
                amplitude_est_mm=_summary_amplitude_mm(method.summary))


def run_cell(args: tuple) -> list[dict]:
    """Simulate (or reuse) one phantom and analyse it with each flow."""
    import cv2

    cv2.setNumThreads(1)
    from app.analysis import AnalysisParameters, analyze_bundle

    cache, cell, seconds, flows = args
    bundle, truth = _phantom(cache, cell, seconds)
    rows = []
    for flow in flows:
        t0 = time.perf_counter()
        try:
            report = analyze_bundle(bundle, AnalysisParameters(flow=flow))
        except Exception as exc:  # a failed cell is a result too: report it, keep going
            rows.extend(dict(cell, flow=flow, method=name, missing=True,
                             error=f"{type(exc).__name__}: {exc}") for name in METHODS)
            continue
        for name in METHODS:
            method = getattr(report.methods, name)
            if method is None:
                rows.append(dict(cell, flow=flow, method=name, missing=True,
                                 error=f"no {name} result"))
                continue
            row = _method_row(cell, flow, name, method, truth)
            row.update(seconds=time.perf_counter() - t0, flow_used=report.flow_used,
                       warnings=list(report.warnings))
            rows.append(row)
    return rows


# ------------------------------------------------------------------------------ tables
def _mae(values: list[float]) -> str:
    return f"{np.mean(values):.3f}" if values else "-"


def _amp_err(rows: list[dict]) -> str:
    errs, ok = [], 0
    for r in rows:
        est = r["amplitude_est_mm"]
        if est is None:
            continue
        errs.append(abs(est - r["truth_mm"]) / r["truth_mm"])
        ok += abs(est - r["truth_mm"]) <= 0.1 * r["truth_mm"] + 0.1
    if not errs:
        return f"- (0/{len(rows)})"
    return f"{100 * np.mean(errs):.0f} % ({ok}/{len(rows)})"


def _freq_cells(rows: list[dict], method: str) -> tuple[str, str]:
    sel = [r for r in rows if r["method"] == method and not r["missing"]]
    every = [e for r in sel for e in r["err_all_hz"]]
    usable = [e for r in sel for e in r["err_usable_hz"]]
    n_u = sum(r["n_usable"] for r in sel)
    n_a = sum(r["n_analysed"] for r in sel)
    return _mae(every), f"{_mae(usable)} ({n_u}/{n_a})"


def _table_6_1_rows(rows: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """The phantom cells behind each of Table 6.1's rows (MJPEG only): amplitude and
    distance rows over the stretched arm in a t-shirt; pose and clothing rows over
    tremors below 10 mm, as the thesis's ablations; combined: every condition < 10 mm."""
    base = [r for r in rows if r["codec"] == "MJPEG q95"]
    stretched = [r for r in base if r["condition"] == "stretched arm"]
    small = [r for r in base if r["amplitude_mm"] < 10]
    groups: dict[tuple[str, str], list[dict]] = {}
    for key in TABLE_6_1:
        kind, label = key
        if kind == "amplitude":
            groups[key] = [r for r in stretched if _amp_bin(r["amplitude_mm"]) == label]
        elif kind == "distance":
            groups[key] = [r for r in stretched if f"{r['distance_m']:g} m" == label]
        elif kind in ("pose", "clothing"):
            cond = "stretched arm" if label == "t-shirt" else label
            groups[key] = [r for r in small if r["condition"] == cond]
        else:
            groups[key] = small
    return groups


def table_6_1(rows: list[dict], flow: str) -> list[str]:
    """Markdown: Table 6.1's values beside the phantom's, row by row: per method the
    frequency MAE over every stationary window after the shake and over the usable ones,
    then each displacement method's amplitude error against the truth."""
    rows = [r for r in rows if r["flow"] == flow]
    label = {"kinect": "Kinect", "poff": "POFF", "marker": "marker", "fusion": "fusion"}
    shown = ("kinect", "poff", "marker", "fusion")
    amplitude = ("poff", "marker", "fusion")
    head = ["Table 6.1 row", "thesis Kinect Hz", "thesis POFF Hz", "thesis marker Hz"]
    head += [f"{label[m]} Hz all | {label[m]} Hz usable (n)" for m in shown]
    head += [f"{label[m]} amplitude error (ok)" for m in amplitude] + ["cells"]
    n_cols = 4 + 2 * len(shown) + len(amplitude) + 1
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (n_cols - 1)]
    for key, sel in _table_6_1_rows(rows).items():
        cells = [f"{key[0]}: {key[1]}", *(f"{v:g}" for v in TABLE_6_1[key])]
        for m in shown:
            cells += list(_freq_cells(sel, m))
        for m in amplitude:
            cells.append(_amp_err([r for r in sel if r["method"] == m and not r["missing"]]))
        cells.append(str(sum(r["method"] == "poff" and not r["missing"] for r in sel)))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def table_codecs(rows: list[dict], flow: str) -> list[str]:
    """Markdown: POFF's summary amplitude over the truth per codec and distance."""
    rows = [r for r in rows if r["flow"] == flow and r["method"] == "poff"
            and not r["missing"] and r["amplitude_est_mm"] is not None]
    lines = ["| codec | distance m | amplitude read / truth: median | range | within goal | "
             "cells |", "|---|---:|---:|---:|---:|---:|"]
    for codec in CODECS:
        for dist in (*DISTANCES_M, None):
            sel = [r for r in rows if r["codec"] == codec
                   and (dist is None or r["distance_m"] == dist)]
            if not sel:
                continue
            ratio = [r["amplitude_est_mm"] / r["truth_mm"] for r in sel]
            ok = sum(abs(r["amplitude_est_mm"] - r["truth_mm"]) <= 0.1 * r["truth_mm"] + 0.1
                     for r in sel)
            where = "all" if dist is None else f"{dist:g}"
            lines.append(f"| {codec} | {where} | {np.median(ratio):.3f} | "
                         f"{min(ratio):.3f}-{max(ratio):.3f} | {ok}/{len(sel)} | {len(sel)} |")
    return lines


def table_cells(rows: list[dict], flow: str) -> list[str]:
    """Markdown: one line per POFF cell (amplitude read, flow used, frequency error)."""
    lines = ["| condition | codec | distance m | amplitude mm | read mm | marker read mm | "
             "flow used | POFF MAE Hz all | Kinect MAE Hz all | marker MAE Hz all |",
             "|---|---|---:|---:|---:|---:|---|---:|---:|---:|"]
    sel = sorted((r for r in rows if r["flow"] == flow and r["method"] == "poff"),
                 key=lambda r: (r["condition"], r["codec"], r["distance_m"], r["amplitude_mm"]))
    for r in sel:
        def twin(method: str, r=r) -> dict | None:
            return next((q for q in rows if q["flow"] == flow and q["method"] == method
                         and all(q[f] == r[f] for f in ("condition", "codec", "distance_m",
                                                        "amplitude_mm"))), None)

        def read(q: dict | None) -> str:
            return ("failed" if q is None or q["missing"] or q["amplitude_est_mm"] is None
                    else f"{q['amplitude_est_mm']:.3f}")

        k, m = twin("kinect"), twin("marker")
        lines.append(f"| {r['condition']} | {r['codec']} | {r['distance_m']:g} | "
                     f"{r['amplitude_mm']:g} | {read(r)} | {read(m)} | "
                     f"{r.get('flow_used', '-')} | {_mae(r.get('err_all_hz', []))} | "
                     f"{_mae(k.get('err_all_hz', [])) if k else '-'} | "
                     f"{_mae(m.get('err_all_hz', [])) if m else '-'} |")
    return lines


# ------------------------------------------------------------------------------ driver
def grid(full: bool, amplitudes=None, distances=None, conditions=None,
         codecs=None) -> list[dict]:
    """The cells to run: the default grid, ``--full``, or the given dimensions."""
    def cells(a, d, c, k):
        return [dict(condition=ci, distance_m=di, amplitude_mm=ai, codec=ki)
                for ci in c for di in d for ai in a for ki in k]

    if full or any(v is not None for v in (amplitudes, distances, conditions, codecs)):
        return cells(amplitudes or AMPLITUDES_MM, distances or DISTANCES_M,
                     conditions or list(CONDITIONS), codecs or list(CODECS))
    out = cells((2.0, 8.0), (2.0, 4.0), list(CONDITIONS), ["MJPEG q95"])
    out += cells((1.0,), DISTANCES_M, ["stretched arm", "sleeve"], list(CODECS))
    unique = {json.dumps(c, sort_keys=True): c for c in out}
    return list(unique.values())


def _print_report(rows: list[dict], flows: list[str]) -> None:
    for flow in flows:
        print(f"\n## flow {flow}: Table 6.1 beside the phantom (MJPEG)\n")
        print("\n".join(table_6_1(rows, flow)))
        print(f"\n## flow {flow}: POFF amplitude by codec\n")
        print("\n".join(table_codecs(rows, flow)))
        print(f"\n## flow {flow}: cells\n")
        print("\n".join(table_cells(rows, flow)))
    errors = sorted({(r["condition"], r["codec"], r["distance_m"], r["amplitude_mm"],
                      r["flow"], r["error"]) for r in rows if r.get("error")})
    for cond, codec, dist, amp, flow, err in errors:
        print(f"\nfailed cell {cond}, {codec}, {dist:g} m, {amp:g} mm, {flow}: {err}")


def _print_imu() -> None:
    try:
        from bench.accuracy_imu import TOLERANCE_HZ, imu_rows
    except ImportError:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from accuracy_imu import TOLERANCE_HZ, imu_rows
    imu = imu_rows()
    print("\n## Real wrist IMU recordings (accelerometer method vs mocap_raw_freq)\n")
    print("| subject | mocap Hz | ours Hz | error Hz | windows |")
    print("|---|---:|---:|---:|---:|")
    for r in imu:
        print(f"| {r['subject']} | {r['mocap_raw_freq']:.1f} | {r['ours']:.2f} | "
              f"{r['error']:+.2f} | {r['n_windows']} |")
    n_ok = sum(abs(r["error"]) <= TOLERANCE_HZ for r in imu)
    print(f"\nwithin {TOLERANCE_HZ} Hz of the mocap peak: {n_ok}/{len(imu)} subjects")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="every condition, distance, "
                    "amplitude and codec")
    ap.add_argument("--amplitudes", type=float, nargs="+", default=None)
    ap.add_argument("--distances", type=float, nargs="+", default=None)
    ap.add_argument("--conditions", nargs="+", default=None, choices=list(CONDITIONS))
    ap.add_argument("--codecs", nargs="+", default=None, choices=list(CODECS))
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--flow", nargs="+", default=["farneback"], choices=["dis", "farneback"])
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--cache", type=Path, default=Path("var/bench"))
    ap.add_argument("--imu", action="store_true", help="also the real IMU section")
    ap.add_argument("--json", type=Path, default=None, help="write the raw rows here")
    args = ap.parse_args(argv)

    cells = grid(args.full, args.amplitudes, args.distances, args.conditions, args.codecs)
    args.cache.mkdir(parents=True, exist_ok=True)
    jobs = [(args.cache, c, args.seconds, tuple(args.flow)) for c in cells]
    t0 = time.perf_counter()
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for k, cell_rows in enumerate(pool.map(run_cell, jobs), 1):
            rows.extend(cell_rows)
            if args.json:  # keep what is done if the run is cut short
                args.json.write_text(json.dumps(rows, indent=1))
            print(f"cell {k}/{len(jobs)} done ({time.perf_counter() - t0:.0f} s)",
                  file=sys.stderr, flush=True)
    print(f"# Phantom grid: {len(cells)} cells, 1920x1080, {args.seconds:g} s each, "
          f"{time.perf_counter() - t0:.0f} s wall on {args.jobs} processes")
    _print_report(rows, args.flow)
    if args.imu:
        _print_imu()
    return 0


if __name__ == "__main__":
    sys.exit(main())
