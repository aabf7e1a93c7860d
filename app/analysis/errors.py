"""Errors raised by the analysis library.

Every error carries a message a clinician or a technician can act on; the
pipeline stores ``str(error)`` as the session's failure reason.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Problem:
    """One problem found in a bundle: where (path inside the bundle) and what."""

    path: str
    message: str

    def __str__(self) -> str:  # pragma: no cover - trivial
        return f"{self.path}: {self.message}"


class AnalysisError(ValueError):
    """Base class: the recording cannot be analysed as it is (no retry helps)."""


class InvalidRecording(AnalysisError):
    """The bundle or one of its files is malformed; ``problems`` lists each issue."""

    def __init__(self, problems: list[Problem] | Problem | str):
        if isinstance(problems, str):
            problems = [Problem("", problems)]
        elif isinstance(problems, Problem):
            problems = [problems]
        self.problems: list[Problem] = list(problems)
        super().__init__("; ".join(f"{p.path}: {p.message}" if p.path else p.message
                                   for p in self.problems))


class NothingToAnalyse(AnalysisError):
    """The recording is valid but holds no window that can be analysed
    (for example the limb never stays still for a whole window)."""


class InvalidSignal(AnalysisError):
    """A signal handed to the signal-processing chain cannot be processed as asked:
    non-finite samples, too few samples (after trimming), or a sample rate or band
    outside its bounds. The message names the broken bound."""
