"""Rules every endpoint module keeps (``app/**/endpoints.py``, ``app/**/*_endpoints.py``).

- Audit events are written through :func:`app.api.deps.audited` (the route is handed an
  :class:`~app.audit.service.AuditedAccess`), never by calling the audit log's writers.
- Request and response models live in the package's ``schemas.py``.
"""
from __future__ import annotations

import ast
import importlib
import inspect
from pathlib import Path

import pytest
from pydantic import BaseModel

APP_DIR = Path(__file__).resolve().parents[2] / "app"
ENDPOINT_MODULES = sorted(p for p in APP_DIR.rglob("*.py")
                          if p.name == "endpoints.py" or p.name.endswith("_endpoints.py"))
#: The audit log's writers (and the module holding them): an endpoint module records
#: through the AuditedAccess it is handed instead.
AUDIT_WRITERS = {"record_event", "record_system_event", "not_found"}
AUDIT_SERVICE = "app.audit.service"


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(APP_DIR.parent).with_suffix("").parts)


def hand_written_audit(source: str) -> list[str]:
    """Where ``source`` reaches for the audit log's writers (imports and attributes)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module in {"app.audit", AUDIT_SERVICE}:
            found += [f"line {node.lineno}: {node.module}.{a.name}" for a in node.names
                      if a.name in AUDIT_WRITERS | {"service"}]
        elif isinstance(node, ast.Import):
            found += [f"line {node.lineno}: import {a.name}" for a in node.names
                      if a.name == AUDIT_SERVICE]
        elif isinstance(node, ast.Attribute) and node.attr in AUDIT_WRITERS - {"not_found"}:
            found.append(f"line {node.lineno}: .{node.attr}")
    return found


def test_the_rule_sees_a_hand_written_event() -> None:
    source = ("from app.audit.service import AuditedAccess, record_event\n"
              "import app.audit.service\n"
              "def route(db):\n    app.audit.service.record_event(db)\n")
    assert hand_written_audit(source) == ["line 1: app.audit.service.record_event",
                                          "line 2: import app.audit.service",
                                          "line 4: .record_event"]
    assert hand_written_audit("from app.audit.service import AuditedAccess\n"
                              "from app.audit import repository\n") == []


def test_there_are_endpoint_modules() -> None:
    names = {module_name(p) for p in ENDPOINT_MODULES}
    assert {"app.dashboard.endpoints", "app.research.endpoints",
            "app.research.fhir_endpoints", "app.ingest.tus.endpoints"} <= names


@pytest.mark.parametrize("path", ENDPOINT_MODULES, ids=module_name)
def test_endpoints_audit_only_through_audited(path: Path) -> None:
    assert hand_written_audit(path.read_text(encoding="utf-8")) == []


@pytest.mark.parametrize("path", ENDPOINT_MODULES, ids=module_name)
def test_endpoints_define_no_schema(path: Path) -> None:
    module = importlib.import_module(module_name(path))
    defined_here = [name for name, obj in inspect.getmembers(module, inspect.isclass)
                    if obj.__module__ == module.__name__ and issubclass(obj, BaseModel)]
    assert defined_here == [], f"move {defined_here} to the package's schemas.py"
