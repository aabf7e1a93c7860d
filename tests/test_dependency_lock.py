"""requirements/*.lock agree with pyproject.toml (scripts/lock writes them; scripts/bootstrap
and CI install from them): every dependency an install declares is pinned in its lock at
a version its specifier allows, and a package has one version in every lock."""
from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from tests.conftest import REPO_DIR

#: Each lock and the extras of the install it pins (scripts/lock, scripts/bootstrap).
LOCKS = {"station": (), "worker": ("worker",), "server": ("server",),
         "dev": ("test", "lint")}


def read_lock(path: Path) -> dict[str, Version]:
    pins: dict[str, Version] = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        name, sep, version = line.partition("==")
        assert sep, f"{path.name}: not an exact pin: {line!r}"
        key = canonicalize_name(name)
        assert key not in pins, f"{path.name}: {name} pinned twice"
        pins[key] = Version(version)
    return pins


def declared(project: dict, extras: tuple[str, ...]) -> list[Requirement]:
    """The requirements of ``pip install .[extras]`` one level deep, the project's own
    extras (``tremor[worker]``) expanded, markers evaluated for this interpreter."""
    optional = project["optional-dependencies"]
    environment = default_environment()
    found: list[Requirement] = []
    pending, seen = list(extras), set()
    lines = list(project["dependencies"])
    while pending:
        extra = pending.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for line in optional[extra]:
            requirement = Requirement(line)
            if canonicalize_name(requirement.name) == canonicalize_name(project["name"]):
                pending.extend(requirement.extras)
            else:
                lines.append(line)
    for line in lines:
        requirement = Requirement(line)
        if requirement.marker is None or requirement.marker.evaluate(environment):
            found.append(requirement)
    return found


def disagreements(project: dict, extras: tuple[str, ...],
                  pins: dict[str, Version]) -> list[str]:
    problems = []
    for requirement in declared(project, extras):
        pinned = pins.get(canonicalize_name(requirement.name))
        if pinned is None:
            problems.append(f"{requirement} is not pinned")
        elif not requirement.specifier.contains(pinned, prereleases=True):
            problems.append(f"{requirement} does not allow the pinned {pinned}")
    return problems


@pytest.fixture(scope="module")
def project() -> dict:
    return tomllib.loads((REPO_DIR / "pyproject.toml").read_text())["project"]


@pytest.mark.parametrize("lock", sorted(LOCKS))
@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_each_lock_pins_what_pyproject_declares(project: dict, lock: str) -> None:
    path = REPO_DIR / "requirements" / f"{lock}.lock"
    problems = disagreements(project, LOCKS[lock], read_lock(path))
    assert not problems, f"{path.name} disagrees with pyproject.toml (run scripts/lock): {problems}"


def test_a_package_has_one_version_in_every_lock() -> None:
    versions: dict[str, dict[str, Version]] = {}
    for lock in LOCKS:
        for name, version in read_lock(REPO_DIR / "requirements" / f"{lock}.lock").items():
            versions.setdefault(name, {})[lock] = version
    split = {name: by_lock for name, by_lock in versions.items()
             if len(set(by_lock.values())) > 1}
    assert not split, f"versions differ between the locks (run scripts/lock): {split}"


def test_the_check_finds_a_widened_or_missing_dependency(project: dict) -> None:
    pins = read_lock(REPO_DIR / "requirements" / "dev.lock")
    assert disagreements(project, LOCKS["dev"], pins) == []
    changed = dict(project, dependencies=[*project["dependencies"], "numpy>=99"])
    assert disagreements(changed, LOCKS["dev"], pins) == [
        f"numpy>=99 does not allow the pinned {pins['numpy']}"]
    missing = {name: version for name, version in pins.items() if name != "pydantic"}
    assert any("pydantic" in p and "not pinned" in p
               for p in disagreements(project, LOCKS["dev"], missing))


@pytest.mark.slow  # 2.3 s on the idle machine (fast tier: under 1 s a test)
def test_the_locks_are_for_this_interpreter() -> None:
    header = (REPO_DIR / "requirements" / "dev.lock").read_text().splitlines()[1]
    assert f"CPython {sys.version_info.major}.{sys.version_info.minor} " in header, header
