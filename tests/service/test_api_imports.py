"""What the API process holds once ``app.main`` is imported: the science and figure
libraries are imported where a request needs them (docs/architecture.md, "What the API
imports"), so a replica starts small and stays under its memory goal while ingesting."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Libraries the API imports only when a request calls into them: SciPy and OpenCV
#: (the analysis, run by the worker), Plotly (the figure endpoints), Arrow (Parquet
#: exports), Celery (the first enqueued analysis).
LAZY_LIBRARIES = ("cv2", "scipy", "plotly", "pyarrow", "celery")

_PROBE = """
import json, resource, sys
import app.main
print(json.dumps({"loaded": sorted({m.split(".")[0] for m in sys.modules}),
                  "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _import_app() -> dict[str, object]:
    done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                          check=True, timeout=120)
    return dict(json.loads(done.stdout.splitlines()[-1]))


@pytest.mark.slow  # 2.1 s on the idle machine (fast tier: under 1 s a test)
def test_importing_the_app_loads_no_heavy_library() -> None:
    probe = _import_app()
    loaded = set(probe["loaded"])  # type: ignore[call-overload]
    assert "fastapi" in loaded  # the probe did import the app
    heavy = sorted(loaded.intersection(LAZY_LIBRARIES))
    assert not heavy, (f"import app.main loads {heavy} (maxrss {probe['maxrss_mb']:.0f} MB); "
                       "import them where a request needs them")


def test_a_lazy_module_imports_on_its_first_attribute_read() -> None:
    probe = (
        "import sys\n"
        "from app.analysis.lazy_module import lazy_module\n"
        "colorsys = lazy_module('colorsys')\n"
        "before = 'colorsys' in sys.modules\n"
        "value = colorsys.rgb_to_hsv(1.0, 0.0, 0.0)\n"
        "print(before, 'colorsys' in sys.modules, value)\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          check=True, timeout=60)
    assert done.stdout.split() == ["False", "True", "(0.0,", "1.0,", "1.0)"]
