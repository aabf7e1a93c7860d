"""``sessions.status`` is written only under ``app/sessions/`` (by
:func:`app.sessions.lifecycle.transition`, and :func:`~app.sessions.lifecycle.new_session`
for a session's birth): every other module asks for a transition.

Anywhere else in ``app/`` this test fails on: an assignment to an attribute ``status``
(``x.status = ...``); a keyword ``status=`` whose value names ``SessionStatus``, or any
``status=`` given to ``RecordingSession(...)`` or to an ``UPDATE``'s ``.values(...)``; a
dict entry ``"status": SessionStatus...``. A response model built from a session's
status (``status=session.status``) is a read and passes.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OWNER = Path("app") / "sessions"


def _names_status_enum(node: ast.AST) -> bool:
    return any(isinstance(n, ast.Name) and n.id == "SessionStatus" for n in ast.walk(node))


def _callee(call: ast.Call) -> str:
    f = call.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""


def _writes(tree: ast.AST) -> list[int]:
    """Line numbers of the writes of a session's status in ``tree`` (module docstring)."""
    lines: list[int] = []
    for node in ast.walk(tree):
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = list(node.targets)
        elif isinstance(node, ast.AugAssign | ast.AnnAssign):
            targets = [node.target]
        lines += [t.lineno for t in targets
                  if isinstance(t, ast.Attribute) and t.attr == "status"]
        if isinstance(node, ast.Call):
            lines += [k.value.lineno for k in node.keywords if k.arg == "status" and (
                _names_status_enum(k.value) or _callee(node) in ("values", "RecordingSession"))]
        if isinstance(node, ast.Dict):
            lines += [k.lineno for k, v in zip(node.keys, node.values, strict=True)
                      if isinstance(k, ast.Constant) and k.value == "status"
                      and _names_status_enum(v)]
    return sorted(lines)


def _offenders(root: Path = ROOT) -> dict[str, list[int]]:
    found: dict[str, list[int]] = {}
    for path in sorted((root / "app").rglob("*.py")):
        rel = path.relative_to(root)
        if OWNER in rel.parents:
            continue
        lines = _writes(ast.parse(path.read_text(), str(path)))
        if lines:
            found[rel.as_posix()] = lines
    return found


def test_only_app_sessions_writes_a_sessions_status() -> None:
    assert _offenders() == {}


def test_the_scan_finds_each_kind_of_write_and_passes_reads(tmp_path: Path) -> None:
    (tmp_path / "app" / "sessions").mkdir(parents=True)
    (tmp_path / "app" / "sessions" / "lifecycle.py").write_text(
        "def transition(db, s):\n    s.status = SessionStatus.done\n"
        "    db.execute(update(T).values(status=to))\n")
    (tmp_path / "app" / "reads.py").write_text(
        "out = View(status=session.status)\nok = session.status == SessionStatus.done\n"
        "x = {'status': session.status}\n")
    assert _offenders(tmp_path) == {}
    (tmp_path / "app" / "writes.py").write_text(
        "s.status = 'done'\n"
        "db.execute(update(RecordingSession).values(status=to))\n"
        "row = RecordingSession(patient_id=p, status=initial)\n"
        "_set(db, sid, status=SessionStatus.failed)\n"
        "values = {'status': SessionStatus.queued}\n")
    assert _offenders(tmp_path) == {"app/writes.py": [1, 2, 3, 4, 5]}
