"""A method is one module: this file defines one (``METHOD``: the clinical method's
window displacements, read through the context, as a method of its own), registers it,
and follows it through the analysis, the progress stages, the report, the store, the
dashboard (summary rows, figures, trends, words), the history and every research export
(rows, agreement, table, FHIR, the method list). No other file names it."""
from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest

from app.analysis.methods import (
    MethodSpec,
    Stage,
    clinical,
    names,
    register,
    registered,
    unregister,
)
from app.analysis.methods.chain import analyse_windows
from app.analysis.methods.context import MethodRun, SessionContext, WindowSignal
from app.analysis.windows import WindowSpan

NAME = "plugin_wrist"


def applies(ctx: SessionContext) -> bool:
    return ctx.run_of(clinical().name) is not None


def run(ctx: SessionContext) -> MethodRun:
    camera = ctx.run_of(clinical().name)
    assert camera is not None
    seen = {o.span.index: o.signal for o in camera.windows}

    def signal_of(span: WindowSpan) -> WindowSignal:
        signal = seen[span.index]
        if signal is None:
            raise ValueError("the clinical method measured nothing here")
        return WindowSignal(signal.displacement_mm, signal.times_s)

    ctx.progress(NAME, 0.0)
    result, windows = analyse_windows(ctx, signal_of, ctx.fs_hz)
    ctx.progress(NAME, 1.0)
    return MethodRun(result, windows, warnings=("the plugin method ran",))


METHOD = MethodSpec(
    name=NAME, label="Plugin wrist (test)", short="Plugin", order=60, run_order=60,
    colour="yellow", dash="longdashdot", symbol="star",
    fhir_text="Plugin wrist method", fhir_device="test rig",
    stages=(Stage(NAME, "running the plugin", 2.0),), applies=applies, run=run,
)


@pytest.fixture
def plugin() -> Iterator[MethodSpec]:
    register(METHOD)
    yield METHOD
    unregister(NAME)


@pytest.fixture(scope="module")
def phantom(phantoms) -> Path:
    from app.analysis.phantom import SimulationParams

    return phantoms.get(SimulationParams(seconds=8.0, width=320, height=180, distance_m=2.0,
                                         peak_to_peak_mm=8.0, accelerometer=False, shake_s=0.0,
                                         seed=11)).bundle_dir


def test_the_registry_refuses_a_name_colour_dash_or_symbol_twice() -> None:
    from dataclasses import replace

    taken = clinical()
    for field in ("name", "colour", "dash", "symbol"):
        with pytest.raises(ValueError, match=f"the {field} of {taken.name!r}"):
            register(replace(METHOD, **{field: getattr(taken, field)}))
        assert NAME not in names()
    register(METHOD)
    try:
        assert names()[-1] == NAME
    finally:
        unregister(NAME)
    assert NAME not in names()


@pytest.mark.slow  # 3.7 s on the idle machine (fast tier: under 1 s a test)
def test_a_plugin_flows_through_report_store_dashboard_and_exports(
        plugin, phantom, app, client, actors) -> None:
    from app.analysis import analyze_bundle
    from app.analysis.report import Report
    from app.core.db import session_scope
    from app.dashboard.palette import METHOD_COLOURS, OKABE_ITO
    from app.dashboard.wording import status_in_words
    from app.pipeline.config import PipelineSettings
    from app.pipeline.requests import ensure_upload_request
    from app.pipeline.run import Run
    from app.pipeline.stages import stage_pct
    from app.research.table import compared_methods
    from tests.service.support import add_patient, add_session

    # the analysis runs it, in its run order, with its progress stage
    stages: list[str] = []
    report = analyze_bundle(phantom, progress=lambda s, f: stages.append(s)
                            if not stages or stages[-1] != s else None)
    assert stages[-1] == NAME and stages.index("spectra") < stages.index(NAME)
    result = report.methods.get(NAME)
    assert result is not None and result.summary.n_windows_total > 0
    assert "the plugin method ran" in report.warnings
    # the report's JSON holds methods.<name>, after the built-in methods, and reads back
    doc = report.model_dump(mode="json")
    assert list(doc["methods"])[-1] == NAME and list(doc["methods"]) == list(names())
    assert Report.model_validate_json(report.model_dump_json()).methods.get(NAME) == result
    # the pipeline's percentages and the dashboard's words know its stage
    assert stage_pct()[NAME][1] == stage_pct()["store"][0]
    assert status_in_words("processing", NAME, 90.0) == "Analysing: running the plugin (90 %)"

    # stored as the pipeline stores a run
    factory = app.state.sessionmaker
    with session_scope(factory) as db:
        patient = add_patient(db, actors.site_a, "MRN-PLUGIN")
        patient_id = patient.id
        sid = add_session(db, patient, actors.station,
                          acquired_at=datetime(2026, 12, 9, 8, 0, tzinfo=UTC)).id
        request_id = ensure_upload_request(db, sid)
    claimed = Run.claim(factory, request_id, "test-worker", PipelineSettings())
    assert claimed.verdict.kind.value == "claimed"
    claimed.store(report, {}, {})

    # the dashboard: its summary row, its figures in its own colour and dash, its trend
    clinician = actors.headers("clinician")
    page = client.get(f"/api/v1/dashboard/sessions/{sid}", headers=clinician).json()
    assert [r["label"] for r in page["report"]["summary"]
            if r["method"] == NAME] == ["Plugin wrist (test)"]
    figures = client.get(f"/api/v1/figures/sessions/{sid}", headers=clinician).json()
    line = next(t for t in figures["displacement"]["data"] if t["meta"]["method"] == NAME)
    assert line["line"] == {"color": OKABE_ITO["yellow"], "dash": "longdashdot", "width": 1.5}
    assert METHOD_COLOURS[NAME] == OKABE_ITO["yellow"]
    assert any(t.get("name", "").startswith("Plugin") for t in figures["psd"]["data"])
    trends = client.get(f"/api/v1/figures/patients/{patient_id}/trends",
                        headers=clinician).json()
    assert any(t.get("meta", {}).get("method") == NAME for limb in trends["limbs"]
               for t in limb["frequency"]["data"])
    history = client.get(f"/api/v1/patients/{patient_id}/history", headers=clinician).json()
    assert len(history["limbs"]["right_forearm"][NAME]) == 1
    csv = client.get(f"/api/v1/patients/{patient_id}/history.csv", headers=clinician).text
    assert f",{NAME}," in csv

    # the research exports: rows, the filter, the agreement, the table, FHIR, the list
    researcher = actors.headers("researcher")
    rows = client.get("/api/v1/research/sessions", params={"method": NAME},
                      headers=researcher).json()["rows"]
    assert len(rows) == 1 and rows[0]["method"] == NAME
    agreement = client.get("/api/v1/research/agreement", params={"method": NAME},
                           headers=researcher)
    assert agreement.status_code == 200 and agreement.json()["method"] == NAME
    assert compared_methods()[-1] == NAME
    fhir = client.get("/api/v1/fhir/Observation", params={"method": NAME},
                      headers=clinician).json()
    assert [e["resource"]["method"]["text"] for e in fhir["entry"]] == ["Plugin wrist method"]
    listed = client.get("/api/v1/research/methods", headers=researcher).json()
    assert [m["name"] for m in listed] == [m.name for m in registered()]
    assert listed[-1]["label"] == "Plugin wrist (test)"
