"""Time from navigation start until every plot of a dashboard page is drawn, in Chromium.

The service runs for real (uvicorn on 127.0.0.1, a throwaway SQLite file or the
PostgreSQL database of ``--database-url``) with one patient of ``--sessions`` analysed
sessions stored exactly as a worker stores a run (``bench/dashboard_speed.py``'s seed:
a synthetic 16 s report each, POFF, Kinect and accelerometer). Debian's Chromium
(``/usr/bin/chromium``, headless, driven by Playwright, 1366x768) signs in as the
clinician and opens the patient page (four trend plots, frequency and amplitude of
each forearm, over ``--sessions`` sessions, and the table of sessions) and the latest
session's report (PSD, displacement and alignment plots), ``--repeat`` + 1 times each.

The figure is the page's own User Timing mark ``plots-drawn`` (``frontend/js/plots.js``:
set in the animation frame after the last ``Plotly.react`` of the page resolved), in ms
since the navigation started (``performance.timeOrigin``): HTML, scripts, plotly.js,
the data and figure requests, and drawing. "first": the first visit after sign-in
(plotly.js and the page's scripts not in the browser's cache yet, the server's figure
caches empty); then the median and 95th percentile of the visits that follow
(everything versioned comes from the browser's cache, figures from the server's).
"drawing ms": the median time the visits spent inside ``Plotly.react`` (the page's
``draw <plot>`` User Timing measures). Goal: every plot drawn ≤ 1 s after navigation.

Run: ``python bench/dashboard_browser.py [--database-url URL] [--sessions 200] [--repeat 10]``
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.config import Settings  # noqa: E402
from app.core.migrate import upgrade_head  # noqa: E402
from app.main import create_app  # noqa: E402
from bench.dashboard_speed import SECRET, seed  # noqa: E402
from tests.service.ingest_helpers import live_server  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1366, "height": 768}
#: The bench clinician of ``bench.dashboard_speed.seed``.
EMAIL, PASSWORD = "bench@clinic.example", "bench password 1"
GOAL_MS = 1000.0


def sign_in(page, base_url: str) -> None:
    page.goto(base_url + "/")
    page.fill("#username", EMAIL)
    page.fill("#password", PASSWORD)
    page.press("#password", "Enter")
    page.wait_for_url(f"{base_url}/patients*")


def plots_drawn_ms(page, url: str, n_plots: int) -> float:
    """Navigate to ``url``; ms from navigation start to the page's ``plots-drawn`` mark
    (which must count ``n_plots`` plots, each with its SVG drawn)."""
    page.goto(url, wait_until="commit")
    page.wait_for_selector("body[data-plots-drawn]", timeout=60_000)
    drawn = page.evaluate("[document.body.dataset.plotsDrawn,"
                          " document.querySelectorAll('.plot[data-ready=\"1\"] .main-svg').length]")
    assert drawn[0] == str(n_plots) and drawn[1] >= n_plots, (url, drawn)
    return float(page.evaluate("performance.getEntriesByName('plots-drawn')[0].startTime"))


def drawing_ms(page) -> float:
    """The visit's time inside ``Plotly.react``: the sum of the page's ``draw …`` measures
    (``frontend/js/plots.js``)."""
    return float(page.evaluate("performance.getEntriesByType('measure')"
                               ".filter(m => m.name.startsWith('draw '))"
                               ".reduce((a, m) => a + m.duration, 0)"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database-url")
    parser.add_argument("--sessions", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="bench-dashboard-browser-") as tmp:
        url = args.database_url or f"sqlite:///{Path(tmp) / 'bench.db'}"
        upgrade_head(url)
        settings = Settings(env="test", database_url=url, secret_key=SECRET, research_key=SECRET,
                            data_dir=Path(tmp) / "data", broker_url=None)
        app = create_app(settings)
        start = time.perf_counter()
        _, patient_id, session_id = seed(app.state.sessionmaker, args.sessions)
        print(f"seeded {args.sessions} sessions in {time.perf_counter() - start:.1f} s "
              f"({url.split(':')[0]})")
        # the seed's sessions are of both forearms: two trend plots each
        pages = [("patient page", f"/patients/{patient_id}", 4),
                 ("session page", f"/sessions/{session_id}", 3)]
        with live_server(app) as base_url, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=CHROMIUM_ARGS)
            try:
                context = browser.new_context(viewport=VIEWPORT)
                page = context.new_page()
                sign_in(page, base_url)
                print(f"{'page':<14} {'first ms':>9} {'median ms':>10} {'p95 ms':>8} "
                      f"{'max ms':>8} {'drawing ms':>11}  goal ≤ {GOAL_MS:.0f} ms")
                for name, path, n_plots in pages:
                    visits = [(plots_drawn_ms(page, base_url + path, n_plots), drawing_ms(page))
                              for _ in range(args.repeat + 1)]
                    first, t = visits[0][0], np.asarray([v[0] for v in visits[1:]])
                    drawing = np.median([v[1] for v in visits[1:]])
                    print(f"{name:<14} {first:>9.0f} {np.median(t):>10.0f} "
                          f"{np.percentile(t, 95):>8.0f} {t.max():>8.0f} {drawing:>11.0f}")
                context.close()
            finally:
                browser.close()
        app.state.engine.dispose()


if __name__ == "__main__":
    main()
