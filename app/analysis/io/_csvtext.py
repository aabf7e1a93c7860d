"""Small helpers shared by the CSV readers: open, split the header, cap problem lists."""
from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

from app.analysis.errors import InvalidRecording, Problem

# A reader reports at most this many row-level problems of one kind per file.
MAX_ROW_PROBLEMS = 5


def open_rows(path: Path, name: str, *, strip: bool = True) -> Iterator[list[str]]:
    """Rows of a comma-separated file (UTF-8, optional BOM, LF or CRLF).

    Leading spaces after a comma are always dropped; ``strip`` also strips each cell.
    """
    try:
        handle = path.open("r", encoding="utf-8-sig", newline="")
    except OSError as exc:
        raise InvalidRecording(Problem(name, f"cannot open: {exc}")) from None
    with handle:
        try:
            reader = csv.reader(handle, skipinitialspace=True)
            if strip:
                for row in reader:
                    yield [cell.strip() for cell in row]
            else:
                yield from reader
        except (UnicodeDecodeError, csv.Error) as exc:
            raise InvalidRecording(Problem(name, f"not a readable UTF-8 CSV file: {exc}")) from None


class ProblemList:
    """Collects problems for one file, keeping at most a few per kind."""

    def __init__(self, name: str):
        self.name = name
        self.problems: list[Problem] = []
        self._counts: dict[str, int] = {}

    def add(self, kind: str, message: str) -> None:
        n = self._counts.get(kind, 0) + 1
        self._counts[kind] = n
        if n <= MAX_ROW_PROBLEMS:
            self.problems.append(Problem(self.name, message))

    def raise_if_any(self) -> None:
        for kind, n in self._counts.items():
            if n > MAX_ROW_PROBLEMS:
                self.problems.append(Problem(self.name, f"... and {n - MAX_ROW_PROBLEMS} more "
                                                        f"rows with the same problem ({kind})"))
        if self.problems:
            raise InvalidRecording(self.problems)


def header_problem(name: str, got: list[str], expected: list[str]) -> InvalidRecording:
    return InvalidRecording(Problem(name, f"header must be {','.join(expected)!r}, "
                                          f"got {','.join(got)!r}"))
