"""Service commands: ``tremor serve``, ``migrate``, ``site add|list``, ``station add``,
``user add``; ``station watch`` (the station's unattended uploader,
:mod:`app.client.watch_cli`).

Only the standard library at import: the database, the web stack and the analysis are
imported by the command that runs, so ``tremor station watch`` and ``--help`` work on
a station install (``pip install "tremor[station]"``).
"""
from __future__ import annotations

import argparse
import getpass
import sys
from pathlib import Path

from app.analysis.io.defaults import DEFAULT_STATION_ID
from app.core.roles import Role


def register(subparsers: argparse._SubParsersAction) -> None:
    serve = subparsers.add_parser(
        "serve", help="run the API (embedded default when TREMOR_DATABASE_URL is unset)",
        description="Without TREMOR_DATABASE_URL: SQLite under --var-dir, migrations run, "
                    "demo site and principals created on first start (credentials printed "
                    "once), sessions analysed in-process. With it: the configured service.")
    serve.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000,
                       help="TCP port (default 8000); checked before anything is set up")
    serve.add_argument("--var-dir", type=Path, default=Path("var"),
                       help="embedded default's folder (default ./var)")
    serve.add_argument("--proxy-headers", action="store_true",
                       help="trust X-Forwarded-For from --forwarded-allow-ips (behind a proxy)")
    serve.add_argument("--forwarded-allow-ips", default="127.0.0.1")
    serve.set_defaults(func=cmd_serve)

    migrate = subparsers.add_parser("migrate", help="bring the database to the latest schema")
    migrate.set_defaults(func=cmd_migrate)

    site = subparsers.add_parser("site", help="manage sites").add_subparsers(
        dest="site_command", required=True, metavar="ACTION")
    site_add = site.add_parser("add", help="create a site; prints its id")
    site_add.add_argument("name")
    site_add.set_defaults(func=cmd_site_add)
    site_list = site.add_parser("list", help="the sites: name, id and number of stations")
    site_list.set_defaults(func=cmd_site_list)

    station = subparsers.add_parser("station", help="manage acquisition stations").add_subparsers(
        dest="station_command", required=True, metavar="ACTION")
    station_add = station.add_parser(
        "add", help="register a station; prints only its API key (shown once)")
    station_add.add_argument("name", nargs="?", default=DEFAULT_STATION_ID,
                             help=f"the station's name (default {DEFAULT_STATION_ID!r}, the "
                                  "station_id `tremor simulate` writes without --url/--key)")
    station_add.add_argument("--site", required=True, help="site name")
    station_add.add_argument("--station-id", default=None,
                             help="the manifests' station_id (default: NAME)")
    station_add.set_defaults(func=cmd_station_add)
    from app.client.watch_cli import configure as configure_watch

    configure_watch(station.add_parser(
        "watch", help="upload every bundle exported to a folder, unattended (resumable)"))

    user = subparsers.add_parser("user", help="manage users").add_subparsers(
        dest="user_command", required=True, metavar="ACTION")
    user_add = user.add_parser("add", help="create a user; prints its id")
    user_add.add_argument("email")
    user_add.add_argument("--role", required=True, choices=[r.value for r in Role])
    user_add.add_argument("--site", required=True, help="site name")
    user_add.add_argument("--password", required=True,
                          help="the password, or '-' to read it from stdin")
    user_add.add_argument("--full-name", default=None)
    user_add.set_defaults(func=cmd_user_add)


def _fail(message: str) -> int:
    print(f"tremor: {message}", file=sys.stderr)
    return 2


def _settings():
    from app.core.config import get_settings

    return get_settings()


def _store_problem(settings) -> str | None:
    """The configured object store checked (bucket, credentials, write permission); this
    host's scratch cleared of what a crash left behind."""
    from app.pipeline.config import get_pipeline_settings
    from app.store import check_store
    from app.store.scratch import Scratch, worker_scratch

    problem = check_store(settings)
    if problem is None:
        Scratch(settings.data_dir).sweep_leftovers()
        # the in-process executor's analyses (the embedded default) run there
        worker_scratch(get_pipeline_settings().work_dir).sweep_leftovers()
    return problem


def _ensure_sqlite_dir(url: str) -> None:
    from sqlalchemy import make_url

    parsed = make_url(url)
    if parsed.drivername.startswith("sqlite") and parsed.database not in (None, "", ":memory:"):
        Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)


def cmd_migrate(_: argparse.Namespace) -> int:
    from sqlalchemy.exc import SQLAlchemyError

    from app.core.db_status import describe_database_error
    from app.core.migrate import upgrade_head

    settings = _settings()
    try:
        _ensure_sqlite_dir(settings.database_url)
        upgrade_head(settings.database_url)
    except SQLAlchemyError as exc:
        return _fail(describe_database_error(exc, settings.database_url))
    except OSError as exc:
        return _fail(f"cannot create the database folder: {exc}")
    print("database at the latest revision", file=sys.stderr)
    return 0


def _session():
    """A unit of work on the configured database, once it is known to be migrated.

    Raises :class:`~app.core.db_status.DatabaseNotReady` (one line: what to run) when
    the database is missing, unreachable or behind the code.
    """
    from app.core.db import make_engine, make_sessionmaker, session_scope
    from app.core.db_status import DatabaseNotReady, database_problem

    settings = _settings()
    problem = database_problem(settings.database_url)
    if problem is not None:
        raise DatabaseNotReady(problem)
    return session_scope(make_sessionmaker(make_engine(settings.database_url)))


def _database_commands(func):
    """Turn a missing, unmigrated or failing database into one line (exit 2)."""
    import functools

    @functools.wraps(func)
    def run(args: argparse.Namespace) -> int:
        from sqlalchemy.exc import SQLAlchemyError

        from app.core.db_status import DatabaseNotReady, describe_database_error

        try:
            return func(args)
        except DatabaseNotReady as exc:
            return _fail(str(exc))
        except SQLAlchemyError as exc:
            return _fail(describe_database_error(exc, _settings().database_url))
    return run


def _site_names(db) -> list[str]:
    from sqlalchemy import select

    from app.models import Site

    return list(db.scalars(select(Site.name).order_by(Site.name)))


def _site_id(db, name: str):
    from app.admin import service

    site = service.site_by_name(db, name)
    if site is None:
        names = _site_names(db)
        known = (f"the sites are {', '.join(repr(n) for n in names)}" if names
                 else "there is no site yet")
        raise LookupError(f"no site named {name!r}: {known} (create one with "
                          f"`tremor site add {name!r}`)")
    return site.id


@_database_commands
def cmd_site_list(_: argparse.Namespace) -> int:
    from sqlalchemy import func, select

    from app.models import Site, Station

    with _session() as db:
        stations = {site_id: n for site_id, n in db.execute(
            select(Station.site_id, func.count(Station.id)).group_by(Station.site_id))}
        sites = [(site_id, name) for site_id, name in
                 db.execute(select(Site.id, Site.name).order_by(Site.name))]
    if not sites:
        print("no site yet (create one with `tremor site add NAME`)", file=sys.stderr)
    for site_id, name in sites:
        print(f"{name}\t{site_id}\t{stations.get(site_id, 0)} station"
              f"{'' if stations.get(site_id, 0) == 1 else 's'}")
    return 0


@_database_commands
def cmd_site_add(args: argparse.Namespace) -> int:
    from app.admin import service
    from app.audit.service import record_system_event
    from app.core.errors import AppError

    try:
        with _session() as db:
            site = service.create_site(db, args.name)
            record_system_event(db, "admin.site.create", site_id=site.id, target_id=site.id,
                                changes={"before": None, "after": service.site_snapshot(site)})
    except AppError as exc:
        return _fail(str(exc))
    print(site.id)
    return 0


@_database_commands
def cmd_station_add(args: argparse.Namespace) -> int:
    from app.admin import service
    from app.audit.service import record_system_event
    from app.core.errors import AppError

    try:
        with _session() as db:
            station, key = service.create_station(db, name=args.name,
                                                  site_id=_site_id(db, args.site),
                                                  station_id=args.station_id)
            record_system_event(db, "admin.station.create", site_id=station.site_id,
                                target_id=station.id, changes={
                                    "before": None, "after": service.station_snapshot(station)})
            print(f"station {station.station_id!r} created in site {args.site!r}; "
                  "its key is shown once", file=sys.stderr)
    except (AppError, LookupError) as exc:
        return _fail(str(exc))
    print(key)
    return 0


@_database_commands
def cmd_user_add(args: argparse.Namespace) -> int:
    from app.admin import service
    from app.admin.schemas import MIN_PASSWORD_CHARS
    from app.audit.service import record_system_event
    from app.core.errors import AppError

    password = args.password
    if password == "-":
        password = (sys.stdin.readline().rstrip("\n") if not sys.stdin.isatty()
                    else getpass.getpass())
    if len(password) < MIN_PASSWORD_CHARS:
        return _fail(f"--password must have at least {MIN_PASSWORD_CHARS} characters")
    try:
        with _session() as db:
            user = service.create_user(db, email=args.email, password=password,
                                       role=Role(args.role), site_id=_site_id(db, args.site),
                                       full_name=args.full_name)
            record_system_event(db, "admin.user.create", site_id=user.site_id,
                                target_id=user.id, changes={
                                    "before": None, "after": service.user_snapshot(user)})
    except (AppError, LookupError) as exc:
        return _fail(str(exc))
    print(user.id)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from app.core.listen import PortUnavailable, bind_listening_socket

    # the port first: a taken one is said before anything is migrated or seeded
    try:
        sock = bind_listening_socket(args.host, args.port)
    except PortUnavailable as exc:
        return _fail(str(exc))
    try:
        return _serve(args, sock)
    finally:
        sock.close()


def _serve(args: argparse.Namespace, sock) -> int:
    import uvicorn

    from app.embedded import NotDevelopment, is_unconfigured, prepare_embedded
    from app.main import create_app

    if is_unconfigured():
        try:
            setup = prepare_embedded(args.var_dir)
        except NotDevelopment as exc:
            return _fail(f"refusing to start: {exc}")
        settings = setup.settings
        if setup.credentials is not None:
            print(setup.credentials.text(), end="")
            print(f"(kept, readable only by you, in {setup.credentials_path})")
        else:
            print(f"Demo credentials: {setup.credentials_path}")
        print(f"Embedded default: SQLite {settings.database_url}, data in {settings.data_dir}; "
              f"open http://{args.host}:{args.port}/", flush=True)
    else:
        try:
            settings = _settings()
        except ValueError as exc:  # pydantic ValidationError: e.g. default secret in production
            return _fail(f"refusing to start: {exc}")
        from app.core.config import PublicSecret, refuse_public_secrets

        try:
            refuse_public_secrets(settings)
        except PublicSecret as exc:
            return _fail(str(exc))
        from app.core.db_status import database_problem

        problem = database_problem(settings.database_url)
        if problem is not None:
            return _fail(f"refusing to start: {problem}")
    problem = _store_problem(settings)
    if problem is not None:
        return _fail(f"refusing to start: {problem}")
    on_shutdown = []
    if settings.broker_url is None:
        from app.pipeline.config import get_pipeline_settings
        from app.pipeline.inprocess import start_inprocess
        from app.store import open_store

        executor = start_inprocess(settings.database_url, open_store(settings),
                                   get_pipeline_settings())
        on_shutdown.append(executor.shutdown)  # a running analysis releases its lease
    config = uvicorn.Config(create_app(settings, on_shutdown=on_shutdown), host=args.host,
                            port=args.port, proxy_headers=args.proxy_headers,
                            forwarded_allow_ips=args.forwarded_allow_ips)
    server = uvicorn.Server(config)
    server.run(sockets=[sock])
    return 0 if server.started else 3
