"""Assemble the dashboard's views from scoped reads.

Every function takes the caller's :class:`~app.auth.principal.Principal` and starts from
:mod:`app.patients.repository` and :mod:`app.sessions.scope` (what the caller may read),
so an object out of scope is ``None`` here and 404 at the endpoint. Nothing is written
(the endpoints append the audit events).
"""
from __future__ import annotations

import json
import threading
import uuid
from collections import OrderedDict, defaultdict

from sqlalchemy.orm import Session

from app.analysis.methods import clinical, names, research_only
from app.analysis.report import Report
from app.auth.principal import Principal
from app.dashboard import figures, reading, repository
from app.dashboard.context import ContextPoint, medication_response, session_context
from app.dashboard.figures import TrendPoint, limb_label
from app.dashboard.notes import note_counts
from app.dashboard.palette import METHOD_LABELS
from app.dashboard.schemas import (
    ChangeView,
    Comparison,
    Difference,
    LatestLimb,
    LimbTrends,
    MethodSummaryRow,
    PatientList,
    PatientPage,
    PatientRow,
    ReportView,
    RunFacts,
    SessionContext,
    SessionPage,
    SessionRow,
    StatusMarks,
    TrendFigures,
    WindowRow,
)
from app.dashboard.wording import (
    evidence_in_words,
    failure_in_words,
    quality_flags_in_words,
    status_in_words,
    verdict_in_words,
    window_flags_in_words,
)
from app.models import Patient, RecordingSession, SessionStatus
from app.models.analysis import AnalysisRun, SessionSummary
from app.patients import repository as patients
from app.pipeline import clinical_run as clinical_runs
from app.pipeline import repository as pipeline
from app.sessions.scope import visible_session

#: The figures of a session report, by name (one builder each, in :mod:`app.dashboard.figures`).
SESSION_FIGURES = {"psd": figures.psd_figure, "displacement": figures.displacement_figure,
                    "alignment": figures.alignment_figure}


#: ``MethodSummary`` fields a summary row carries under the same names.
SUMMARY_ROW_FIELDS = {"verdict", "verdict_reasons", "dominant_frequency_hz", "frequency_iqr_hz",
                      "peak_to_peak_mm", "peak_to_peak_iqr_mm", "rms_mm", "detection_limit_mm",
                      "n_windows", "usable_s", "limited", "peak_to_peak_ci_mm"}


def _limb_order(limb: str) -> tuple[bool, str]:
    """Right before left, as clinicians read them."""
    return (not limb.startswith("right"), limb)


def list_patients(db: Session, principal: Principal, query: str | None = None,
                  limit: int = 200) -> PatientList:
    """The caller's patients with last session, latest POFF per limb and status marks."""
    rows = patients.list_patients(db, principal, external_id=query or None, limit=limit)
    ids = [p.id for p, _, _ in rows]
    latest: dict[uuid.UUID, dict[str, LatestLimb]] = defaultdict(dict)
    for s in repository.current_summaries(db, ids, methods=[clinical().name]):
        if s.verdict is None:
            continue
        # oldest first: the last one written for a limb is the latest; "no tremor" and
        # "not measurable" are results too
        latest[s.patient_id][s.limb] = LatestLimb(
            limb=s.limb, limb_label=limb_label(s.limb), session_id=s.session_id,
            acquired_at=s.acquired_at, verdict=s.verdict,
            verdict_words=verdict_in_words(s.verdict), frequency_hz=s.dominant_frequency_hz,
            peak_to_peak_mm=s.peak_to_peak_mm, detection_limit_mm=s.detection_limit_mm,
            limited=s.limited and s.verdict == "tremor")
    counts = repository.status_counts(db, ids)
    unopened = repository.unopened_done_counts(db, ids, principal.id)
    out = []
    for patient, n_sessions, last in rows:
        c = counts[patient.id]
        out.append(PatientRow(
            id=patient.id, external_id=patient.external_id, n_sessions=n_sessions,
            last_session_at=last,
            latest=[latest[patient.id][limb]
                    for limb in sorted(latest[patient.id], key=_limb_order)],
            marks=StatusMarks(new=unopened.get(patient.id, 0), queued=c["queued"],
                              processing=c["processing"], failed=c["failed"]),
        ))
    out.sort(key=lambda r: (
        r.last_session_at is None,
        -(r.last_session_at.timestamp() if r.last_session_at else 0),
    ))
    return PatientList(patients=out)


def _session_words(s: RecordingSession) -> str:
    return status_in_words(SessionStatus(s.status).value, s.stage, s.progress_pct, s.error)


def patient_page(db: Session, principal: Principal, patient_id: uuid.UUID) -> PatientPage | None:
    """One patient's sessions (newest first) with their POFF summary; ``None`` if out of scope."""
    patient = patients.get_patient(db, principal, patient_id)
    if patient is None:
        return None
    sessions = patients.patient_sessions(db, patient.id)
    poff = {s.session_id: s
            for s in repository.current_summaries(db, [patient.id], methods=[clinical().name])}
    unopened = repository.unopened_session_ids(db, [s.id for s in sessions], principal.id)
    n_notes = note_counts(db, [s.id for s in sessions])
    rows = []
    for s in sessions:
        summary = poff.get(s.id)
        rows.append(SessionRow(
            context=context_of(s), acknowledged=s.acknowledged_at is not None,
            n_notes=n_notes.get(s.id, 0),
            id=s.id, acquired_at=s.acquired_at, limb=s.limb, limb_label=limb_label(s.limb),
            pose=s.pose,
            clothing=s.clothing, status=s.status, status_words=_session_words(s),
            is_new=s.status == SessionStatus.done and s.id in unopened,
            stage=s.stage, progress_pct=s.progress_pct, error=s.error,
            poff_verdict=summary.verdict if summary else None,
            verdict_words=verdict_in_words(summary.verdict) if summary and summary.verdict
            else None,
            poff_frequency_hz=summary.dominant_frequency_hz if summary else None,
            poff_peak_to_peak_mm=summary.peak_to_peak_mm if summary else None,
            poff_peak_to_peak_ci_mm=_ci(summary),
            poff_detection_limit_mm=summary.detection_limit_mm if summary else None,
            n_windows=summary.n_windows if summary else 0,
            n_windows_total=summary.n_windows_total if summary else 0,
            usable_s=summary.usable_s if summary else None,
            # the caution is for numbers: a summary without a tremor has none to doubt
            limited=(summary.limited and summary.verdict == "tremor") if summary else None,
        ))
    response = medication_response(
        (ContextPoint(task=s.task, limb=s.limb, medication_state=s.medication_state,
                      peak_to_peak_mm=poff[s.id].peak_to_peak_mm)  # type: ignore[arg-type]
         for s in sessions if s.id in poff and poff[s.id].peak_to_peak_mm is not None),
        limb_label)
    return PatientPage(id=patient.id, external_id=patient.external_id, sessions=rows,
                       medication_response=response)


def _ci(summary: SessionSummary | None) -> list[float] | None:
    if summary is None or summary.peak_to_peak_ci_low_mm is None \
            or summary.peak_to_peak_ci_high_mm is None:
        return None
    return [summary.peak_to_peak_ci_low_mm, summary.peak_to_peak_ci_high_mm]


def context_of(s: RecordingSession) -> SessionContext:
    """The session row's clinical context, with the hours since the last dose."""
    return session_context(s.task, s.medication_state, s.last_dose_at, s.stimulation,
                           s.acquired_at)


#: One trend point as read (:data:`repository.TREND_COLUMNS`, then the POFF quartiles of
#: frequency and peak to peak): plain values, hashable, the key of the figures' cache.
TrendRow = tuple


def trend_rows(db: Session, patient: Patient, task: str | None = None) -> tuple[TrendRow, ...]:
    """Every method's current session summary of ``patient`` (not the research-only
    methods) with its session's context, POFF with the quartiles of its usable windows;
    only sessions of ``task`` when given. Two indexed queries at most (the quartiles of
    runs already seen are kept)."""
    shown = set(names()) - set(research_only())
    main = clinical().name
    rows = [r for r in repository.trend_rows(db, patient.id, task) if r[4] in shown]
    quartiles = repository.run_window_quartiles(db, {r[1] for r in rows if r[4] == main}, main)
    out = []
    for r in rows:
        q = quartiles.get(r[1], {}) if r[4] == main else {}
        out.append((*r, q.get("frequency_hz"), q.get("peak_to_peak_mm")))
    return tuple(out)


def trend_point(row: TrendRow) -> TrendPoint:
    """The :class:`TrendPoint` of one row of :func:`trend_rows`."""
    (session_id, _run_id, acquired_at, limb, method, frequency_hz, peak_to_peak_mm, n_windows,
     usable_s, limited, task, medication, stimulation, verdict, detection_limit_mm, fq, aq) = row
    return TrendPoint(
        session_id=str(session_id), acquired_at=acquired_at, limb=limb, method=method,
        frequency_hz=frequency_hz, peak_to_peak_mm=peak_to_peak_mm,
        frequency_q1_hz=fq[0] if fq else None, frequency_q3_hz=fq[1] if fq else None,
        peak_to_peak_q1_mm=aq[0] if aq else None, peak_to_peak_q3_mm=aq[1] if aq else None,
        n_windows=n_windows, usable_s=usable_s, limited=bool(limited),
        task=task, medication_state=medication, stimulation=stimulation, verdict=verdict,
        detection_limit_mm=detection_limit_mm)


def trend_points(db: Session, patient: Patient, task: str | None = None) -> list[TrendPoint]:
    """The trend points of ``patient`` (sessions of ``task`` only, when given)."""
    return [trend_point(r) for r in trend_rows(db, patient, task)]


def _figure_dict(fig) -> dict[str, object]:
    return json.loads(figures.figure_json(fig))


def patient_trends_json(db: Session, principal: Principal, patient_id: uuid.UUID,
                        task: str | None = None) -> str | None:
    """:class:`TrendFigures` as JSON text: frequency and amplitude trend figures for each
    limb with data (sessions of ``task`` only, when given); ``None`` if out of scope."""
    patient = patients.get_patient(db, principal, patient_id)
    if patient is None:
        return None
    key = (patient.id, task, repository.trend_summary_ids(db, patient.id, task))
    with _TRENDS_LOCK:
        if key in _TRENDS:
            _TRENDS.move_to_end(key)
            return _TRENDS[key]
    body = trends_json(trend_rows(db, patient, task))
    with _TRENDS_LOCK:
        _TRENDS[key] = body
        while len(_TRENDS) > _TRENDS_MAX:
            _TRENDS.popitem(last=False)
    return body


#: Trend figures JSON by (patient, task, the ids of the summaries drawn): those ids name
#: what the figures show (:func:`repository.trend_summary_ids`), so a request reads them
#: only, and the points and figures are built again once a run is stored.
_TRENDS: OrderedDict[tuple[uuid.UUID, str | None, tuple[int, ...]], str] = OrderedDict()
_TRENDS_MAX = 256
_TRENDS_LOCK = threading.Lock()


def trends_json(rows: tuple[TrendRow, ...]) -> str:
    """:class:`TrendFigures` JSON of ``rows`` (:func:`trend_rows`)."""
    points = [trend_point(r) for r in rows]
    limbs = sorted({p.limb for p in points}, key=_limb_order)
    return TrendFigures(limbs=[
        LimbTrends(limb=limb, label=limb_label(limb),
                   frequency=_figure_dict(figures.frequency_trend_figure(points, limb)),
                   amplitude=_figure_dict(figures.amplitude_trend_figure(points, limb)))
        for limb in limbs]).model_dump_json()


#: Figures JSON of the latest session reports, by (session, run number): a stored run
#: never changes, so its figures are built once per process.
_SESSION_FIGURES: OrderedDict[tuple[uuid.UUID, int], str] = OrderedDict()
_SESSION_FIGURES_MAX = 64
_SESSION_FIGURES_LOCK = threading.Lock()


def session_figures_json(session_id: uuid.UUID, run_number: int, report: Report) -> str:
    """``{psd, displacement, alignment}`` of a run as JSON text (cached, see above)."""
    key = (session_id, run_number)
    with _SESSION_FIGURES_LOCK:
        if key in _SESSION_FIGURES:
            _SESSION_FIGURES.move_to_end(key)
            return _SESSION_FIGURES[key]
    body = "{" + ",".join(f'"{kind}":{figures.figure_json(build(report))}'
                          for kind, build in SESSION_FIGURES.items()) + "}"
    with _SESSION_FIGURES_LOCK:
        _SESSION_FIGURES[key] = body
        while len(_SESSION_FIGURES) > _SESSION_FIGURES_MAX:
            _SESSION_FIGURES.popitem(last=False)
    return body


def session_report(db: Session, principal: Principal, session_id: uuid.UUID
                   ) -> tuple[RecordingSession, Report | None, int | None] | None:
    """The session (scoped), its clinical run's report (``None`` until analysed) and the
    run number."""
    session = visible_session(db, principal, session_id)
    if session is None:
        return None
    run = clinical_runs.clinical_run(db, session.id)
    if run is None:
        return session, None, None
    report = pipeline.served_report(run)  # None while an older-schema run is reprocessed
    if report is None:
        return session, None, None
    return session, report, run.run_number


def session_reading(session: RecordingSession, report: Report) -> reading.Reading:
    """The clinical method's :class:`~app.dashboard.reading.Reading` of a session's report."""
    result = getattr(report.methods, clinical().name)
    return reading.reading_of_summary(
        result.summary, session_id=session.id, acquired_at=session.acquired_at,
        limb=session.limb, task=session.task, pose=session.pose,
        medication_state=session.medication_state)


def patient_readings(db: Session, patient_id: uuid.UUID) -> list[reading.Reading]:
    """The clinical method's reading of every analysed session of a patient, oldest first."""
    return [reading.reading_of_row(row, task=task, pose=pose, medication_state=medication)
            for row, task, pose, medication
            in repository.clinical_rows(db, [patient_id], clinical().name)]


def parameters_in_words(changed: dict[str, object]) -> str:
    """e.g. "band_hz 9.5-10.0, window_s 8.0" (the names as the API takes them)."""
    def value(v: object) -> str:
        return "-".join(str(x) for x in v) if isinstance(v, list | tuple) else str(v)

    return ", ".join(f"{name} {value(v)}" for name, v in changed.items())


def run_facts(db: Session, run: AnalysisRun, clinical: bool,
              session: RecordingSession | None = None) -> RunFacts:
    """Who asked for ``run`` and its parameters, in words; with ``session`` its headline."""
    changed = clinical_runs.changed_parameters(run.parameters)
    asked = clinical_runs.requester_words(clinical_runs.requested_by(db, run))
    words = f"Run {run.run_number}: " + (
        f"other parameters than the defaults ({parameters_in_words(changed)})" if changed
        else "the default parameters")
    words += f", asked for by {asked}" if asked else ", the upload's analysis"
    words += ". The clinical run." if clinical else ". Not the clinical run."
    report = pipeline.served_report(run) if session is not None else None
    headline = (reading.headline(session_reading(session, report), limb_label(session.limb))
                if session is not None and report is not None else None)
    return RunFacts(run_number=run.run_number, algorithm_version=run.algorithm_version,
                    clinical=clinical, changed_parameters=changed, requested_by=asked,
                    finished_at=run.finished_at, headline=headline, words=words)


def _report_view(report: Report, run_number: int,
                 session: RecordingSession | None = None) -> ReportView:
    summary, windows = [], {}
    max_travel_mm = report.parameters.max_travel_mm
    for name, result in report.methods.present():
        s = result.summary
        summary.append(MethodSummaryRow(
            **s.model_dump(include=SUMMARY_ROW_FIELDS), method=name, label=METHOD_LABELS[name],
            verdict_words=verdict_in_words(s.verdict),
            n_windows_total=s.n_windows_total or len(result.windows),
            evidence_words=evidence_in_words(s)))
        windows[name] = [WindowRow(
            start_s=w.start_s, duration_s=w.duration_s,
            dominant_frequency_hz=w.dominant_frequency_hz,
            burg_frequency_hz=w.burg_frequency_hz, lsq_frequency_hz=w.lsq_frequency_hz,
            peak_to_peak_mm=w.peak_to_peak_mm, rms_mm=w.rms_mm,
            snr_db=w.quality.snr_db, usable=w.usable,
            flags=window_flags_in_words(w, max_travel_mm)) for w in result.windows]
    facts = report.session.model_dump(mode="json", exclude={"station_id", "body_id"})
    headline = (reading.headline(session_reading(session, report), limb_label(session.limb))
                if session is not None else None)
    return ReportView(run_number=run_number, algorithm_version=report.algorithm_version,
                      facts=facts, summary=summary, headline=headline,
                      quality_words=quality_flags_in_words(report), windows=windows)


def session_page(db: Session, principal: Principal, session_id: uuid.UUID) -> SessionPage | None:
    """A session's status, progress, failure reason in words, and its report view.

    The latest stored report is shown whatever the status: a reprocess that is running
    or has failed never hides it (the failure is shown beside it).
    """
    found = session_report(db, principal, session_id)
    if found is None:
        return None
    session, report, run_number = found
    patient = db.get(Patient, session.patient_id)
    assert patient is not None
    status = SessionStatus(session.status)
    view = _report_view(report, run_number or 0, session) if report is not None else None
    runs = [r for r, _ in pipeline.runs_of(db, session.id)]
    shown = next((r for r in runs if r.run_number == run_number), None)
    if view is not None and shown is not None:
        view.run = run_facts(db, shown, clinical=True)
    others = [run_facts(db, r, clinical=False, session=session)
              for r in reversed(runs) if shown is None or r.id != shown.id]
    return SessionPage(
        id=session.id, patient_id=patient.id, external_id=patient.external_id,
        acquired_at=session.acquired_at, limb=session.limb, limb_label=limb_label(session.limb),
        pose=session.pose, clothing=session.clothing, status=status,
        status_words=_session_words(session),
        stage=session.stage, progress_pct=session.progress_pct, error=session.error,
        failure_words=failure_in_words(session.error) if status is SessionStatus.failed else None,
        report=view,
        context=context_of(session), operator_notes=session.operator_notes,
        acknowledged_at=session.acknowledged_at,
        change=_change_of(db, session, report),
        other_runs=others,
        may_promote=bool(others) and clinical_runs.may_change_clinical_results(
            db, principal, session.patient_id),
    )


def _change_of(db: Session, session: RecordingSession, report: Report | None
               ) -> ChangeView | None:
    """Change since the patient's last comparable session (:func:`reading.change_since`)."""
    if report is None:
        return None
    return reading.change_since(session_reading(session, report),
                                patient_readings(db, session.patient_id))


#: Summary numbers a comparison sets side by side: (field, words, unit).
COMPARED_FIELDS = (("dominant_frequency_hz", "dominant frequency", "Hz"),
                   ("peak_to_peak_mm", "peak to peak", "mm"),
                   ("rms_mm", "RMS", "mm"),
                   ("usable_s", "usable signal", "s"))


def _differences(a: ReportView | None, b: ReportView | None) -> list[Difference]:
    rows_a = {r.method: r for r in (a.summary if a else [])}
    rows_b = {r.method: r for r in (b.summary if b else [])}
    out = []
    for method in names():
        ra, rb = rows_a.get(method), rows_b.get(method)
        if ra is None and rb is None:
            continue
        for field, words, unit in COMPARED_FIELDS:
            va = getattr(ra, field) if ra else None
            vb = getattr(rb, field) if rb else None
            out.append(Difference(method=method, label=METHOD_LABELS[method], quantity=words,
                                  unit=unit, a=va, b=vb,
                                  b_minus_a=vb - va if va is not None and vb is not None else None))
    return out


class NotComparable(ValueError):
    """The two sessions cannot be compared (different patients, or one session twice)."""


def compare_sessions(db: Session, principal: Principal, first_id: uuid.UUID,
                     second_id: uuid.UUID) -> Comparison | None:
    """Two sessions of one patient side by side, the earlier as A: their pages, the summary
    numbers with differences, and the two POFF PSDs overlaid. ``None`` if either is out of
    scope; :class:`NotComparable` for two patients or one session twice."""
    if first_id == second_id:
        raise NotComparable("pick two different sessions")
    found = [session_report(db, principal, i) for i in (first_id, second_id)]
    if found[0] is None or found[1] is None:
        return None
    (s1, r1, _), (s2, r2, _) = found[0], found[1]
    if s1.patient_id != s2.patient_id:
        raise NotComparable("the two sessions belong to different patients")
    p1, p2 = session_page(db, principal, s1.id), session_page(db, principal, s2.id)
    if p1 is None or p2 is None:
        return None
    (a, report_a), (b, report_b) = sorted([(p1, r1), (p2, r2)], key=lambda pr: pr[0].acquired_at)
    psd = figures.comparison_psd_figure(
        [(f"A {a.acquired_at:%Y-%m-%d %H:%M}", report_a),
         (f"B {b.acquired_at:%Y-%m-%d %H:%M}", report_b)])
    sessions = {s1.id: s1, s2.id: s2}
    change = None
    if report_a is not None and report_b is not None:
        change = reading.change_between(session_reading(sessions[a.id], report_a),
                                        session_reading(sessions[b.id], report_b),
                                        other="session A")
    return Comparison(patient_id=a.patient_id, external_id=a.external_id, a=a, b=b,
                      differences=_differences(a.report, b.report), psd=_figure_dict(psd),
                      change=change)
