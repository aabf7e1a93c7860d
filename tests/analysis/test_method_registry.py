"""The registry below the report: the report schema lists methods and finds the skeleton
method by what the methods declare, without importing any method or its context."""
from __future__ import annotations

import subprocess
import sys

from app.analysis.methods import kinect, registered, skeleton
from app.analysis.report import Alignment


def test_an_alignment_stored_without_a_reference_was_found_on_the_skeleton() -> None:
    stored = Alignment.model_validate({"offset_s": 0.25, "ncc_peak": 0.9, "drift_ppm": None})
    assert [m.name for m in registered() if m.skeleton] == [kinect.NAME]
    assert skeleton() is kinect.METHOD
    assert stored.reference == kinect.NAME


def test_the_report_schema_imports_no_method_and_no_context() -> None:
    code = ("import sys, app.analysis.report; "
            "print(sorted(m for m in sys.modules if m.startswith('app.analysis.methods.')))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    assert out.strip() == "['app.analysis.methods.registry']"
