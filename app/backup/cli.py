"""``tremor backup DEST``, ``tremor restore SRC`` and ``tremor check``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    backup = subparsers.add_parser(
        "backup", help="write a consistent backup (database dump and stored files) to DEST",
        description="A logical dump of every table from one snapshot, then every stored "
                    "file, each verified by its SHA-256; DEST must not exist.")
    backup.add_argument("dest", type=Path)
    backup.set_defaults(func=cmd_backup)
    restore = subparsers.add_parser(
        "restore", help="verify the backup SRC and load it into an empty database",
        description="Verifies every table checksum and stored file first; the database "
                    "(TREMOR_DATABASE_URL) is migrated and must hold no rows.")
    restore.add_argument("src", type=Path)
    restore.set_defaults(func=cmd_restore)
    check = subparsers.add_parser(
        "check", help="verify every stored file and every database reference to one",
        description="Hashes every file of the store; every file a session names must "
                    "exist with its size. Exit status 1 when anything is wrong.")
    check.set_defaults(func=cmd_check)


def _engine():
    from app.core.config import get_settings
    from app.core.db import make_engine

    settings = get_settings()
    return settings, make_engine(settings.database_url)


def cmd_backup(args: argparse.Namespace) -> int:
    from app.backup.archive import BackupError, backup
    from app.store import StoreError, StoreUnavailable, open_store

    settings, engine = _engine()
    try:
        summary = backup(engine, open_store(settings), args.dest)
    except (BackupError, OSError, StoreError, StoreUnavailable) as exc:
        print(f"tremor: backup failed: {exc}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    print(f"backup in {args.dest}: {sum(summary.tables.values())} rows in "
          f"{len(summary.tables)} tables, {summary.objects} files ({summary.bytes} bytes)")
    return 0


def cmd_restore(args: argparse.Namespace) -> int:
    from app.backup.archive import BackupError, restore
    from app.core.migrate import upgrade_head
    from app.store import StoreError, StoreUnavailable, open_store
    from app.store.scratch import Scratch

    settings, engine = _engine()
    try:
        upgrade_head(settings.database_url)
        summary = restore(engine, open_store(settings), args.src, Scratch(settings.data_dir))
    except (BackupError, OSError, StoreError, StoreUnavailable) as exc:
        print(f"tremor: restore failed: {exc}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    print(f"restored {sum(summary.tables.values())} rows and {summary.objects} files")
    return 0


def cmd_check(_: argparse.Namespace) -> int:
    from app.backup.check import check_store
    from app.core.db import make_sessionmaker
    from app.store import StoreError, StoreUnavailable, open_store

    settings, engine = _engine()
    try:
        with make_sessionmaker(engine)() as db:
            report = check_store(db, open_store(settings))
    except (StoreError, StoreUnavailable) as exc:
        print(f"tremor: check failed: {exc}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    from app.pipeline.config import get_pipeline_settings
    from app.store.scratch import Scratch, worker_scratch

    for scratch in (Scratch(settings.data_dir), worker_scratch(get_pipeline_settings().work_dir)):
        report.problems.extend(
            f"{leftover.path}: scratch left by a stopped process ({leftover.size_bytes} bytes; "
            "the next start removes it)" for leftover in scratch.leftovers()
            if leftover.n_entries)
    for problem in report.problems:
        print(problem)
    print(f"{report.objects} files ({report.bytes} bytes), {report.references} references, "
          f"{report.unreferenced} unreferenced: "
          + ("all good" if report.ok else f"{len(report.problems)} problems"), file=sys.stderr)
    return 0 if report.ok else 1
