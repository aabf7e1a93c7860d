"""Content-versioned URLs of the dashboard's own scripts and style sheets.

Every ``.js`` and ``.css`` file under ``frontend/`` (``vendor/`` aside: its names carry
their version already) is also served as ``/static/<dir>/<stem>.<hash>.<ext>``, where
``<hash>`` is the start of the SHA-256 of the bytes served under that name. A browser
may keep such a file for a year without asking again: a changed file has another name.

The HTML pages name the versioned URLs, so a reload fetches no script or style sheet
again. ES modules import each other by relative path (``import ... from "./api.js"``);
those specifiers are rewritten to the imported module's versioned name before the
importer is hashed, so a change in ``api.js`` gives every module importing it (and every
page loading those) a new name too.

The set is built once per process from the files on disk (they do not change under a
running service) and is a pure function of them.
"""
from __future__ import annotations

import gzip
import hashlib
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path, PurePosixPath

#: Hex digits of the SHA-256 in a versioned name (48 bits: no collision among a few dozen files).
HASH_DIGITS = 12
#: File kinds that get a versioned name.
VERSIONED_SUFFIXES = (".js", ".css")
#: ``import ... from "./x.js"``, ``import "./x.js"`` and ``import("./x.js")`` (relative only).
_IMPORT = re.compile(r"""(\bfrom\s*|\bimport\s*\(?\s*)(["'])(\.{1,2}/[^"']+\.js)\2""")
#: ``src="/static/..."`` and ``href="/static/..."`` in a page.
_PAGE_REFERENCE = re.compile(r"""\b(src|href)=(["'])/static/([^"'?#]+)\2""")


@dataclass(frozen=True)
class Asset:
    """One versioned file: its served bytes (imports rewritten), gzip of them, its name."""

    path: str  #: relative to ``frontend/``, e.g. ``js/api.3f2a1b9c0d4e.js``
    body: bytes
    gzipped: bytes
    media_type: str


@dataclass(frozen=True)
class Page:
    """A page's HTML with versioned references, and its entity tag."""

    body: bytes
    etag: str


def versioned_name(path: str, body: bytes) -> str:
    """``js/api.js`` + bytes → ``js/api.<hash>.js``."""
    p = PurePosixPath(path)
    digest = hashlib.sha256(body).hexdigest()[:HASH_DIGITS]
    return str(p.with_name(f"{p.stem}.{digest}{p.suffix}"))


def _media_type(path: str) -> str:
    return "text/javascript" if path.endswith(".js") else "text/css"


class Assets:
    """The versioned files of one ``frontend/`` directory and its pages."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._sources = {
            str(p.relative_to(root).as_posix()): p.read_bytes()
            for p in sorted(root.rglob("*"))
            if p.is_file() and p.suffix in VERSIONED_SUFFIXES
            and p.relative_to(root).parts[0] != "vendor"}
        #: plain name (``js/api.js``) → versioned name (``js/api.<hash>.js``)
        self.names: dict[str, str] = {}
        #: versioned name → the file served under it
        self.files: dict[str, Asset] = {}
        self._pages: dict[str, Page] = {}
        for path in self._sources:
            self._version(path, ())

    def _version(self, path: str, importing: tuple[str, ...]) -> str:
        """The versioned name of ``path``, versioning the modules it imports first."""
        if path in self.names:
            return self.names[path]
        if path in importing:
            raise ValueError(f"import cycle among the dashboard's modules: "
                             f"{' -> '.join((*importing, path))}")
        body = self._sources[path]
        if path.endswith(".js"):
            body = self._rewrite_imports(path, body, (*importing, path))
        name = versioned_name(path, body)
        self.names[path] = name
        self.files[name] = Asset(path=name, body=body,
                                 gzipped=gzip.compress(body, compresslevel=9, mtime=0),
                                 media_type=_media_type(path))
        return name

    def _rewrite_imports(self, path: str, body: bytes, importing: tuple[str, ...]) -> bytes:
        here = PurePosixPath(path).parent

        def replace(match: re.Match[str]) -> str:
            target = _normalise(here / match.group(3))
            if target not in self._sources:
                return match.group(0)  # not one of ours: the browser reports it missing
            versioned = PurePosixPath(self._version(target, importing))
            relative = _relative(versioned, here)
            return f"{match.group(1)}{match.group(2)}{relative}{match.group(2)}"

        return _IMPORT.sub(replace, body.decode("utf-8")).encode("utf-8")

    def page(self, name: str) -> Page:
        """The page ``name`` (``patients.html``) naming versioned scripts and styles."""
        if name not in self._pages:
            self._pages[name] = self._build_page(name)
        return self._pages[name]

    def _build_page(self, name: str) -> Page:
        html = (self.root / name).read_text(encoding="utf-8")

        def replace(match: re.Match[str]) -> str:
            versioned = self.names.get(match.group(3))
            if versioned is None:
                return match.group(0)
            return f"{match.group(1)}={match.group(2)}/static/{versioned}{match.group(2)}"

        body = _PAGE_REFERENCE.sub(replace, html).encode("utf-8")
        return Page(body=body, etag='"' + hashlib.sha256(body).hexdigest()[:2 * HASH_DIGITS] + '"')


def _normalise(path: PurePosixPath) -> str:
    parts: list[str] = []
    for part in path.parts:
        if part == "..":
            if parts:
                parts.pop()
        elif part != ".":
            parts.append(part)
    return "/".join(parts)


def _relative(target: PurePosixPath, here: PurePosixPath) -> str:
    """``target`` as a relative module specifier from the directory ``here``."""
    up = len(here.parts)
    common = 0
    # the common leading directories: the shorter path ends the comparison
    for a, b in zip(here.parts, target.parent.parts, strict=False):
        if a != b:
            break
        common += 1
    prefix = "../" * (up - common) if up > common else "./"
    return prefix + "/".join(target.parts[common:])


@lru_cache(maxsize=4)
def assets_of(root: Path) -> Assets:
    """The versioned files of ``root``, built on first use (one per process)."""
    return Assets(root)
