"""FHIR R4 resources of tremor measurements (pure functions building JSON dicts).

One ``Observation`` per session × method: ``code`` SNOMED CT 26079004 |Tremor|,
``method`` and ``device`` (as each method declares them, :mod:`app.analysis.methods`),
``effectiveDateTime``, the verdict as ``interpretation``, and two components, the
dominant frequency (UCUM ``Hz``) and the peak-to-peak amplitude (UCUM ``mm``), coded
(system :data:`QUANTITY_SYSTEM`) by the names the history, the research rows and their
exports give them: ``dominant_frequency_hz``, ``peak_to_peak_mm``. Without a tremor
(verdict ``no_tremor`` or ``not_measurable``) the components carry a
``dataAbsentReason`` instead of a value. Observations are returned in a ``searchset``
``Bundle``.

A clinic visit (:mod:`app.dashboard.visits`) is one ``DiagnosticReport``: ``code``
SNOMED CT 26079004 |Tremor|, the visit's span as ``effectivePeriod``, one ``result``
reference per session to its Observation (:func:`observation_id`, the id this module's
Observations carry for clinicians) and the headlines in words as ``conclusion``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from app.analysis.methods import spec

#: The media type of a FHIR JSON resource (FHIR R4, "Resource Formats").
MEDIA_TYPE = "application/fhir+json"
SNOMED = "http://snomed.info/sct"
UCUM = "http://unitsofmeasure.org"
DATA_ABSENT = "http://terminology.hl7.org/CodeSystem/data-absent-reason"
CATEGORY = "http://terminology.hl7.org/CodeSystem/observation-category"
#: This service's own code systems (methods, measured quantities, verdicts).
METHOD_SYSTEM = "urn:tremor:fhir:method"
QUANTITY_SYSTEM = "urn:tremor:fhir:quantity"
VERDICT_SYSTEM = "urn:tremor:fhir:verdict"
#: Patient identifier systems: the research pseudonym, a site's hospital ids.
PSEUDONYM_SYSTEM = "urn:tremor:research-pseudonym"

TREMOR_SNOMED = "26079004"
_ABSENT = {"no_tremor": ("not-applicable", "Not Applicable")}
_UNKNOWN = ("unknown", "Unknown")


@dataclass(frozen=True)
class ObservationFacts:
    """What one Observation states; ``effective`` is an ISO date or date-time."""

    id: str
    subject_system: str
    subject_value: str
    effective: str
    method: str
    limb: str
    verdict: str | None
    dominant_frequency_hz: float | None
    peak_to_peak_mm: float | None


@dataclass(frozen=True)
class DiagnosticReportFacts:
    """What one visit's DiagnosticReport states; times are ISO date-times with a zone."""

    id: str
    subject_system: str
    subject_value: str
    start: str
    end: str
    issued: str
    #: (Observation id, what it says in words) per session of the visit.
    results: list[tuple[str, str]]
    conclusion: str


def observation_id(session: str, method: str) -> str:
    """The id of one session × method's Observation (clinicians' view): the session's id
    and the method."""
    return f"{session}-{method}"


def hospital_id_system(site_code_or_id: str) -> str:
    """The identifier system of one site's hospital ids."""
    return f"urn:tremor:site:{site_code_or_id}:hospital-id"


def _component(code: str, text: str, value: float | None, unit: str,
               verdict: str | None) -> dict[str, Any]:
    component: dict[str, Any] = {
        "code": {"coding": [{"system": QUANTITY_SYSTEM, "code": code, "display": text}],
                 "text": text}}
    if value is not None:
        component["valueQuantity"] = {"value": value, "unit": unit, "system": UCUM, "code": unit}
    else:
        absent, display = _ABSENT.get(verdict or "", _UNKNOWN)
        component["dataAbsentReason"] = {"coding": [{"system": DATA_ABSENT, "code": absent,
                                                     "display": display}]}
    return component


def observation(facts: ObservationFacts) -> dict[str, Any]:
    """One FHIR R4 Observation (JSON) of one session × method."""
    method = spec(facts.method)
    method_text, device = method.fhir_text, method.fhir_device
    resource: dict[str, Any] = {
        "resourceType": "Observation",
        "id": facts.id,
        "status": "final",
        "category": [{"coding": [{"system": CATEGORY, "code": "exam", "display": "Exam"}]}],
        "code": {"coding": [{"system": SNOMED, "code": TREMOR_SNOMED, "display": "Tremor"}],
                 "text": "Tremor"},
        "subject": {"identifier": {"system": facts.subject_system, "value": facts.subject_value}},
        "effectiveDateTime": facts.effective,
        "bodySite": {"text": facts.limb.replace("_", " ")},
        "method": {"coding": [{"system": METHOD_SYSTEM, "code": facts.method,
                               "display": method_text}], "text": method_text},
        "device": {"display": device},
        "component": [
            _component("dominant_frequency_hz", "Dominant tremor frequency",
                       facts.dominant_frequency_hz, "Hz", facts.verdict),
            _component("peak_to_peak_mm", "Peak-to-peak tremor amplitude",
                       facts.peak_to_peak_mm, "mm", facts.verdict),
        ],
    }
    if facts.verdict is not None:
        resource["interpretation"] = [{"coding": [{"system": VERDICT_SYSTEM,
                                                   "code": facts.verdict}],
                                       "text": facts.verdict.replace("_", " ")}]
    return resource


def searchset(resources: list[dict[str, Any]], *, self_url: str,
              next_url: str | None) -> dict[str, Any]:
    """A ``searchset`` Bundle of ``resources`` with its self and next links."""
    links = [{"relation": "self", "url": self_url}]
    if next_url is not None:
        links.append({"relation": "next", "url": next_url})
    return {
        "resourceType": "Bundle",
        "type": "searchset",
        "link": links,
        "entry": [{"resource": r, "search": {"mode": "match"}} for r in resources],
    }


def diagnostic_report(facts: DiagnosticReportFacts) -> dict[str, Any]:
    """One FHIR R4 DiagnosticReport (JSON) of a clinic visit."""
    return {
        "resourceType": "DiagnosticReport",
        "id": facts.id,
        "status": "final",
        "category": [{"text": "Tremor measurement"}],
        "code": {"coding": [{"system": SNOMED, "code": TREMOR_SNOMED, "display": "Tremor"}],
                 "text": "Tremor measurement, visit summary"},
        "subject": {"identifier": {"system": facts.subject_system, "value": facts.subject_value}},
        "effectivePeriod": {"start": facts.start, "end": facts.end},
        "issued": facts.issued,
        "result": [{"reference": f"Observation/{ident}", "display": words}
                   for ident, words in facts.results],
        "conclusion": facts.conclusion,
    }
