"""``tremor worker``: start a Celery worker on the analysis and control queues."""
from __future__ import annotations

import argparse
import os


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "worker", help="run a processing worker (Celery on TREMOR_BROKER_URL)",
        description="Analyse queued sessions. Needs TREMOR_BROKER_URL (Redis), "
                    "TREMOR_DATABASE_URL and the object store (TREMOR_STORE_URL and "
                    "TREMOR_S3_*); add workers on more machines with the same settings.")
    p.add_argument("--concurrency", "-c", type=int, default=None,
                   help="worker processes (default: number of CPUs)")
    p.add_argument("--pool", choices=["prefork", "solo", "threads"], default="prefork",
                   help="execution pool (time limits need prefork)")
    p.add_argument("--queues", "-Q", default=None,
                   help="comma-separated queues (default: the analysis and control queues)")
    p.add_argument("--sweep-every", type=float, default=None, metavar="S",
                   help="seconds between recovery sweeps (default TREMOR_PIPELINE_SWEEP_EVERY_S; "
                        "0: only at start)")
    p.add_argument("--hostname", "-n", default=None, help="worker node name")
    p.add_argument("--nice", type=int, default=10, metavar="N",
                   help="lower the worker's CPU priority by N (0-19, default 10): analyses are "
                        "batch work, so on a machine shared with the API they yield the CPU "
                        "to interactive requests (see docs/benchmarks.md, Pipeline)")
    p.add_argument("--loglevel", "-l", default="INFO")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from workers.compute import one_thread_environment, prepare_analysis_process

    one_thread_environment(os.environ)  # before NumPy or OpenCV loads (workers.compute)
    from app.core.config import PublicSecret, get_settings, refuse_public_secrets
    from app.store import check_store

    settings = get_settings()
    try:
        refuse_public_secrets(settings)
    except PublicSecret as exc:
        raise SystemExit(f"tremor worker: {exc}") from None
    if not settings.broker_url:
        raise SystemExit("tremor worker: TREMOR_BROKER_URL is not set (without a broker, "
                         "`tremor serve` analyses sessions in-process)")
    problem = check_store(settings)
    if problem is not None:
        raise SystemExit(f"tremor worker: refusing to start: {problem}")
    if not 0 <= args.nice <= 19:
        raise SystemExit(f"--nice must be within 0..19, got {args.nice}")
    if args.nice:
        os.nice(args.nice)
    if args.sweep_every is not None:
        if args.sweep_every < 0:
            raise SystemExit("--sweep-every must be >= 0 seconds")
        os.environ["TREMOR_PIPELINE_SWEEP_EVERY_S"] = str(args.sweep_every)
    from app.pipeline.config import get_pipeline_settings
    from workers.celery_app import celery_app

    pipeline = get_pipeline_settings()
    queues = args.queues or f"{pipeline.analysis_queue},{pipeline.control_queue}"
    argv = ["worker", f"--loglevel={args.loglevel}", f"--pool={args.pool}", f"--queues={queues}",
            "--without-gossip", "--without-mingle", "--without-heartbeat"]
    if args.concurrency:
        argv.append(f"--concurrency={args.concurrency}")
    if args.hostname:
        argv.append(f"--hostname={args.hostname}")
    if args.pool != "prefork":  # analyses run in this process (prefork: workers.signals)
        prepare_analysis_process()
    celery_app.worker_main(argv=argv)
    return 0
