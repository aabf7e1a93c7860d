"""A method's name is written only in its own module under ``app/analysis/methods/``:
every other module asks the registry (``app.analysis.methods``), so adding, renaming or
removing a method is one file.

A string literal equal to a method's name anywhere else in ``app/`` or in the pages
(``frontend/``, without the vendored libraries) fails this test, except where the same
word names something that is not the method, listed below with what it names there.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from app.analysis.methods import names

ROOT = Path(__file__).resolve().parents[2]
METHODS_DIR = ROOT / "app" / "analysis" / "methods"

#: Files where a method's word names something else, and the words that may appear there.
NOT_A_METHOD: dict[str, tuple[frozenset[str], str]] = {
    "app/analysis/io/manifest.py": (
        frozenset({"kinect"}), "the manifest's capture part (RECORDING_FORMAT.md)"),
    "app/analysis/io/k4a_writer.py": (
        frozenset({"kinect"}), "the manifest's Kinect v2 part, replaced by azure_kinect"),
    "app/analysis/phantom/_simulate.py": (
        frozenset({"kinect", "accelerometer", "marker"}),
        "the manifest's parts and directories, the phantom's truth and random streams"),
    "app/analysis/accelerometer.py": (
        frozenset({"accelerometer"}), "the sensor, in the record checks' messages"),
}


def _python_literals(path: Path) -> set[str]:
    return {node.value for node in ast.walk(ast.parse(path.read_text(), str(path)))
            if isinstance(node, ast.Constant) and isinstance(node.value, str)}


def _page_literals(path: Path) -> set[str]:
    return {m.group(2) for m in re.finditer(r"([\"'`])([A-Za-z_]+)\1", path.read_text())}


def _offenders(root: Path = ROOT) -> dict[str, set[str]]:
    methods = set(names())
    methods_dir = root / METHODS_DIR.relative_to(ROOT)
    found: dict[str, set[str]] = {}
    sources = [(p, _python_literals) for p in (root / "app").rglob("*.py")
               if methods_dir not in p.parents]
    sources += [(p, _page_literals) for p in (root / "frontend").rglob("*")
                if p.suffix in (".js", ".html") and "vendor" not in p.parts]
    for path, literals in sources:
        rel = path.relative_to(root).as_posix()
        allowed = NOT_A_METHOD.get(rel, (frozenset(), ""))[0]
        hits = (literals(path) & methods) - allowed
        if hits:
            found[rel] = hits
    return found


@pytest.mark.slow  # 1.5 s on the idle machine (fast tier: under 1 s a test)
def test_method_names_are_written_only_in_their_modules() -> None:
    assert _offenders() == {}


def test_the_scan_finds_a_name_in_code_and_pages_but_not_in_words(tmp_path: Path) -> None:
    name = names()[0]
    (tmp_path / "app" / "analysis" / "methods").mkdir(parents=True)
    (tmp_path / "frontend" / "js").mkdir(parents=True)
    (tmp_path / "frontend" / "vendor").mkdir(parents=True)
    (tmp_path / "app" / "analysis" / "methods" / "own.py").write_text(f"NAME = {name!r}\n")
    (tmp_path / "app" / "words.py").write_text(f'"""{name} in a docstring"""\nX = "a {name}"\n')
    (tmp_path / "frontend" / "vendor" / "lib.js").write_text(f'const m = "{name}";\n')
    assert _offenders(tmp_path) == {}
    (tmp_path / "app" / "uses.py").write_text(f"if method == {name!r}:\n    pass\n")
    (tmp_path / "frontend" / "js" / "page.js").write_text(f"let shown = `{name}`;\n")
    assert _offenders(tmp_path) == {"app/uses.py": {name}, "frontend/js/page.js": {name}}


def test_every_exception_is_still_needed() -> None:
    for rel, (words, _) in NOT_A_METHOD.items():
        used = _python_literals(ROOT / rel) & words
        assert used == words, f"{rel} no longer writes {sorted(words - used)}: drop it"
