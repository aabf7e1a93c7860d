"""Run the Alembic migrations programmatically (``tremor migrate``, embedded default, tests)."""
from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

_REPO_DIR = Path(__file__).resolve().parents[2]


def migrations_dir() -> Path:
    """``migrations/`` beside the ``app`` package (source tree, editable or Docker install)."""
    for candidate in (_REPO_DIR / "migrations", Path.cwd() / "migrations"):
        if (candidate / "env.py").is_file():
            return candidate
    raise FileNotFoundError(
        f"migrations/ not found beside {_REPO_DIR} nor in {Path.cwd()}; "
        "run from the source tree or install it editable"
    )


def alembic_config(url: str) -> Config:
    ini = migrations_dir().parent / "alembic.ini"
    config = Config(str(ini)) if ini.is_file() else Config()
    config.set_main_option("script_location", str(migrations_dir()))
    config.attributes["url"] = url
    config.attributes["configure_logger"] = False
    return config


def upgrade_head(url: str) -> None:
    """Bring the database at ``url`` to the latest revision."""
    command.upgrade(alembic_config(url), "head")
