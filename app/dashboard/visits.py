"""A visit: every analysed limb × task of one patient's sessions taken together.

A visit is a run of a patient's sessions each acquired within :data:`VISIT_GAP_H` hours
of the one before it (a clinic visit takes under a few hours, an OFF/ON levodopa
challenge included; visits of one patient are days apart): no table of visits is kept,
the sessions' own times say it. The summary has one row per session (limb × task ×
medication state) with its headline (:func:`app.dashboard.reading.headline`), the
clinician's ratings and the change since the last comparable session *before* the visit;
the left-right asymmetry per task and medication state (right / left peak-to-peak, its
interval and flag, :func:`app.analysis.change.amplitude_ratio`). :func:`fhir_report`
states the same as a FHIR R4 ``DiagnosticReport`` referencing the clinical method's
Observations (the ids ``GET /api/v1/fhir/Observation`` serves to clinicians).
"""
from __future__ import annotations

import uuid
from collections import defaultdict
from collections.abc import Sequence
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy.orm import Session

from app.analysis.change import amplitude_ratio
from app.analysis.method_names import CLINICAL_METHOD
from app.auth.principal import Principal
from app.dashboard import reading
from app.dashboard.context import MEDICATION_WORDS, TASK_WORDS
from app.dashboard.figures import limb_label
from app.dashboard.ratings import current_scores
from app.dashboard.schemas import Asymmetry, VisitRow, VisitSummary
from app.dashboard.service import patient_readings
from app.models import Patient, RecordingSession, utcnow
from app.patients import repository as patients
from app.research import fhir
from app.sessions.scope import visible_session

#: Sessions of one patient this close (hours) to the one before belong to one visit.
VISIT_GAP_H = 4.0
_TASK_ORDER = {"rest": 0, "postural": 1, "kinetic": 2, "other": 3}
_MEDICATION_ORDER = {"off": 0, "on": 1, "unknown": 2}


def visit_groups(times: Sequence[datetime], gap_h: float = VISIT_GAP_H) -> list[list[int]]:
    """Indices of ``times`` grouped into visits (each within ``gap_h`` of the previous
    one in time order), the visits oldest first."""
    order = sorted(range(len(times)), key=lambda i: times[i])
    groups: list[list[int]] = []
    for i in order:
        if groups and times[i] - times[groups[-1][-1]] <= timedelta(hours=gap_h):
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


def _row_order(r: reading.Reading) -> tuple[int, bool, int, datetime]:
    return (_TASK_ORDER.get(r.task, 9), not r.limb.startswith("right"),
            _MEDICATION_ORDER.get(r.medication_state, 9), r.acquired_at)


def _asymmetry(rows: Sequence[reading.Reading]) -> list[Asymmetry]:
    """Right / left per task and medication state: the last session of each side."""
    sides: dict[tuple[str, str], dict[str, reading.Reading]] = defaultdict(dict)
    for r in sorted(rows, key=lambda r: r.acquired_at):
        if r.measured and r.limb.split("_")[0] in ("right", "left"):
            sides[(r.task, r.medication_state)][r.limb.split("_")[0]] = r
    out = []
    for (task, medication), pair in sorted(sides.items(), key=lambda kv: (
            _TASK_ORDER.get(kv[0][0], 9), _MEDICATION_ORDER.get(kv[0][1], 9))):
        if set(pair) != {"right", "left"}:
            continue
        right, left = pair["right"], pair["left"]
        item = Asymmetry(
            task=task, task_words=TASK_WORDS.get(task, task), medication_state=medication,
            medication_words=MEDICATION_WORDS.get(medication, medication),
            right_session_id=right.session_id, left_session_id=left.session_id,
            right_peak_to_peak_mm=right.amplitude_mm, left_peak_to_peak_mm=left.amplitude_mm,
            words="")
        if right.amplitude_mm is not None and left.amplitude_mm is not None:
            change = amplitude_ratio(left.amplitude_mm, left.peak_to_peak_ci_mm,
                                     right.amplitude_mm, right.peak_to_peak_ci_mm)
            item.ratio, item.beyond_noise = change.ratio, change.beyond_noise
            item.ratio_ci = list(change.ci) if change.ci else None
            interval = ("no interval" if change.ci is None else
                        f"95 % interval {change.ci[0]:.2f}-{change.ci[1]:.2f}")
            verdict = ("" if change.beyond_noise is None else
                       ": beyond measurement noise" if change.beyond_noise else
                       ": within measurement noise")
            item.words = f"Right {change.ratio:.2f} × left ({interval}){verdict}"
        elif right.amplitude_mm is None and left.amplitude_mm is None:
            item.words = "No tremor detected on either side"
        else:
            tremor, none = ("Right", left) if right.amplitude_mm is not None else ("Left", right)
            limit = ("" if none.detection_limit_mm is None
                     else f" (under {none.detection_limit_mm:.1f} mm)")
            item.words = f"{tremor} only: no tremor detected on the other side{limit}"
        out.append(item)
    return out


def visit_summary(db: Session, principal: Principal, session_id: uuid.UUID
                  ) -> VisitSummary | None:
    """The visit containing ``session_id`` (module doc); ``None`` if out of scope."""
    anchor = visible_session(db, principal, session_id)
    if anchor is None:
        return None
    patient = db.get(Patient, anchor.patient_id)
    assert patient is not None
    sessions: list[RecordingSession] = patients.patient_sessions(db, patient.id)
    groups = visit_groups([s.acquired_at for s in sessions])
    index = next(k for k, g in enumerate(groups)
                 if any(sessions[i].id == anchor.id for i in g))
    visit = [sessions[i] for i in groups[index]]
    ids = {s.id for s in visit}
    start, end = min(s.acquired_at for s in visit), max(s.acquired_at for s in visit)
    readings = patient_readings(db, patient.id)
    here = sorted((r for r in readings if r.session_id in ids), key=_row_order)
    before = [r for r in readings if r.acquired_at < start]
    scores = current_scores(db, [r.session_id for r in here])
    rows = [VisitRow(headline=reading.headline(r, limb_label(r.limb)),
                     ratings=scores.get(r.session_id, {}),
                     change=reading.change_since(r, before)) for r in here]
    previous = groups[index - 1] if index > 0 else None
    words = " · ".join(dict.fromkeys(
        f"{TASK_WORDS.get(r.task, r.task)} {MEDICATION_WORDS.get(r.medication_state, '')}"
        for r in here))
    return VisitSummary(
        patient_id=patient.id, external_id=patient.external_id, anchor_session_id=anchor.id,
        start=start, end=end, gap_h=VISIT_GAP_H, rows=rows, asymmetry=_asymmetry(here),
        not_analysed=len(ids) - len(here),
        previous_visit_start=(min(sessions[i].acquired_at for i in previous)
                              if previous else None), words=words)


def fhir_report(visit: VisitSummary, site_id: uuid.UUID, now: datetime | None = None
                ) -> dict[str, Any]:
    """The visit as a FHIR R4 ``DiagnosticReport`` (JSON) whose ``result`` names each
    row's Observation of the clinical method."""
    lines = []
    for row in visit.rows:
        h = row.headline
        estimates = "; ".join(e.text for e in h.estimates)
        lines.append(f"{h.limb_label}, {h.task_words}, {h.medication_words}: {h.sentence}"
                     + (f". {estimates}" if estimates else "")
                     + (f". Change: {row.change.words}" if row.change else "") + ".")
    lines.extend(f"Asymmetry ({a.task_words}, {a.medication_words}): {a.words}."
                 for a in visit.asymmetry)
    return fhir.diagnostic_report(fhir.DiagnosticReportFacts(
        id=f"visit-{visit.anchor_session_id}",
        subject_system=fhir.hospital_id_system(str(site_id)), subject_value=visit.external_id,
        start=visit.start.isoformat(), end=visit.end.isoformat(),
        issued=(now or utcnow()).isoformat(),
        results=[(fhir.observation_id(str(row.headline.session_id), CLINICAL_METHOD),
                  f"{row.headline.limb_label}, {row.headline.task_words}: "
                  f"{row.headline.verdict_words}") for row in visit.rows],
        conclusion=" ".join(lines) or "No analysed session in this visit."))
