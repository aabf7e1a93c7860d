import { api, apiPoll, draftField, el, fmt, fmtDate, medicationWords, requireLogin, showError } from "./api.js";
import { drawFigure, markPlotsDrawn, printHeader } from "./plots.js";
import { noteForm, showNotes } from "./notes.js";

const sessionId = location.pathname.split("/").filter(Boolean)[1];
const POLL_MS = 2000;
const state = document.getElementById("state");
const report = document.getElementById("report");
// The method whose windows are listed: the first of the summary (the clinical method,
// the registry listing it first) until another is chosen.
let shownMethod = null;
let windowsByMethod = {};

function facts(s) {
  const dl = document.getElementById("facts");
  const rows = [
    ["Patient", s.external_id],
    ["Recorded", fmtDate(s.acquired_at)],
    ["Limb", s.limb_label],
    ["Pose", s.pose],
    ["Clothing", s.clothing || "–"],
    ["Task", s.context.task],
    ["Medication", medicationWords(s.context.medication_state) +
      (s.context.last_dose_at ? ` (last dose ${fmtDate(s.context.last_dose_at)}, ${fmt(s.context.hours_since_dose_h, 1, "h")} before)` : "")],
    ["Stimulation (DBS)", s.context.stimulation],
  ];
  if (s.operator_notes) rows.push(["Operator note", s.operator_notes]);
  if (s.report) {
    const f = s.report.facts;
    rows.push(["Duration", fmt(f.duration_s, 1, "s")],
      ["Video", `${f.video_width}×${f.video_height} ${f.video_codec}, ${fmt(f.fps, 1, "fps")}`],
      ["Wrist distance", fmt(f.wrist_depth_m, 2, "m")],
      ["Accelerometer", f.accelerometer_device ? `${f.accelerometer_device} (${fmt(f.accelerometer_rate_hz, 0, "Hz")})` : "none"],
      ["Algorithm", s.report.algorithm_version]);
  }
  dl.replaceChildren(...rows.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
}

function showState(s) {
  if (s.status === "queued" || s.status === "processing") {
    const pct = s.status === "processing" && s.progress_pct != null ? Math.round(s.progress_pct) : null;
    const bar = el("progress", { id: "progress", max: "100", "aria-label": "Analysis progress" });
    if (pct !== null) bar.value = pct;
    state.replaceChildren(el("div", { class: "panel processing", "data-status": s.status },
      el("p", { id: "status-words" }, s.status_words), bar,
      el("p", { class: "muted" }, "This page updates by itself.")));
    return;
  }
  if (s.status === "failed") {
    const acked = Boolean(s.acknowledged_at);
    const button = el("button", { type: "button", id: "acknowledge", class: "secondary no-print" },
      acked ? "Withdraw acknowledgement" : "Acknowledge (remove from Needs attention)");
    button.addEventListener("click", async () => {
      button.disabled = true;
      await api(`/api/v1/dashboard/sessions/${sessionId}/acknowledgement`, { method: acked ? "DELETE" : "PUT" });
      await load();
    });
    state.replaceChildren(el("div", { class: "panel failed", role: "alert", "data-status": "failed" },
      el("h2", {}, s.report ? `The latest analysis failed; the report below is run ${s.report.run_number}`
                            : "Analysis failed"),
      el("p", { id: "failure-reason" }, s.failure_words),
      el("p", { id: "acknowledged", class: "muted" }, acked ? `Acknowledged ${fmtDate(s.acknowledged_at)}: not in Needs attention.` : ""),
      button));
    return;
  }
  state.replaceChildren();
}

// The windows' spread (interquartile range) in brackets, "< 0.01" where it rounds to
// zero (a steady tremor), nothing where there is no spread to state.
function spread(value) {
  if (value == null) return "";
  const words = value < 0.005 ? "< 0.01" : fmt(value, 2);
  return el("span", { class: "muted", "data-role": "spread" }, ` (${words})`);
}

function summaryTable(rows) {
  document.querySelector("#summary tbody").replaceChildren(...rows.map((r) => el("tr", { "data-method": r.method },
    el("th", { scope: "row" }, r.label),
    el("td", { class: "verdict", title: r.verdict_reasons.join(" ") }, r.verdict_words),
    el("td", { class: "num", "data-field": "dominant_frequency_hz" }, fmt(r.dominant_frequency_hz, 2), spread(r.frequency_iqr_hz)),
    el("td", { class: "num", "data-field": "peak_to_peak_mm" }, fmt(r.peak_to_peak_mm, 2), spread(r.peak_to_peak_iqr_mm)),
    el("td", { class: "num", "data-field": "rms_mm" }, fmt(r.rms_mm, 2)),
    el("td", { class: "num" }, `${r.n_windows} of ${r.n_windows_total}`),
    el("td", { class: "num", "data-field": "usable_s" }, fmt(r.usable_s, 0)),
    el("td", { class: r.limited ? "limited" : "", "data-limited": String(r.limited) }, r.evidence_words))));
}

function qualityList(words) {
  const ul = document.getElementById("quality");
  ul.replaceChildren(...(words.length ? words.map((w) => el("li", {}, w))
    : [el("li", { class: "ok" }, "No quality problem found.")]));
}

function windowTable() {
  const rows = windowsByMethod[shownMethod] || [];
  document.querySelector("#windows tbody").replaceChildren(...rows.map((w) => el("tr", { class: w.usable ? "" : "unusable" },
    el("td", { class: "num" }, fmt(w.start_s, 1)),
    el("td", { class: "num" }, fmt(w.duration_s, 1)),
    el("td", { class: "num" }, fmt(w.dominant_frequency_hz, 2)),
    el("td", { class: "num" }, fmt(w.burg_frequency_hz, 2)),
    el("td", { class: "num" }, fmt(w.lsq_frequency_hz, 2)),
    el("td", { class: "num" }, fmt(w.peak_to_peak_mm, 2)),
    el("td", { class: "num" }, fmt(w.rms_mm, 2)),
    el("td", { class: "num" }, fmt(w.snr_db, 1)),
    el("td", {}, w.usable ? "yes" : "no"),
    el("td", {}, w.flags.join("; ")))));
  for (const b of document.querySelectorAll("#window-method button")) {
    b.setAttribute("aria-pressed", String(b.dataset.method === shownMethod));
  }
}

function showHeadline(s) {
  const h = s.report.headline;
  document.getElementById("headline").hidden = !h;
  if (!h) return;
  const title = `${h.limb_label}, ${h.task_words}, ${h.medication_words}`;
  document.getElementById("headline-heading").textContent = title;
  const sentence = document.getElementById("headline-sentence");
  sentence.dataset.verdict = h.verdict || "";
  sentence.textContent = h.sentence;
  const show = (id, text) => {
    const node = document.getElementById(id);
    node.hidden = !text;
    node.textContent = text || "";
  };
  show("headline-advice", h.advice ? `What to do: ${h.advice}` : "");
  show("headline-limited", h.limited_words);
  const c = s.change;
  show("change", c ? `Change since ${fmtDate(c.previous_acquired_at, false)} (same limb, task and medication): ${c.words}.` : "");
  if (c) document.getElementById("change").dataset.beyondNoise = String(c.beyond_noise);
  // the detectable change is about a ratio: said only beside one
  show("mdc", c && c.ratio !== null && c.mdc_words ? c.mdc_words + "." : "");
  document.getElementById("visit-link").href = `/visits/${sessionId}`;
}

function scoreText(v) {
  return v === null || v === undefined ? "not rated" : String(v);
}

// The clinician's own rating of each item the task rates, beside the estimate; a
// chosen score is a draft (kept across a re-sign-in) until it is saved.
async function showRatings(s) {
  const h = s.report.headline;
  const tbody = document.querySelector("#estimates tbody");
  const estimates = new Map(((h && h.estimates) || []).map((e) => [e.item, e]));
  let body;
  try {
    body = await api(`/api/v1/dashboard/sessions/${sessionId}/ratings`);
  } catch (e) {
    if (e.status === 401) return;
    throw e;
  }
  document.getElementById("estimates").hidden = !body.ratings.length;
  tbody.replaceChildren(...body.ratings.map((r) => {
    const e = estimates.get(r.item);
    const select = el("select", { id: `rating-${r.item}`, "aria-label": `Your rating of ${r.scale} ${r.item}` },
      el("option", { value: "" }, "not rated"),
      ...r.allowed_scores.map((v) => el("option", { value: String(v) }, String(v))));
    select.value = r.score === null ? "" : String(r.score);
    const draft = draftField(select, `rating.${sessionId}.${r.item}`);
    const save = el("button", { type: "button", class: "secondary save-rating" }, "Save");
    const status = el("span", { class: "muted rating-status", role: "status" },
      r.version ? `${scoreText(r.score)} by ${r.author}, ${fmtDate(r.at)} (version ${r.version})` : "");
    save.addEventListener("click", async () => {
      save.disabled = true;
      try {
        const saved = await api(`/api/v1/dashboard/sessions/${sessionId}/ratings/${encodeURIComponent(r.item)}`, {
          method: "PUT", headers: { "Content-Type": "application/json" },
          body: JSON.stringify({ score: select.value === "" ? null : Number(select.value) }),
        });
        draft.clear();
        status.textContent = `${scoreText(saved.score)} by ${saved.author}, saved (version ${saved.version})`;
      } catch (err) {
        status.textContent = err.message;
      } finally {
        save.disabled = false;
      }
    });
    return el("tr", { "data-item": r.item },
      el("th", { scope: "row" }, `${r.scale} ${r.item}`, el("br"), el("span", { class: "muted" }, r.title)),
      el("td", { class: "estimate" }, e ? e.text.replace(`${r.scale} ${r.item} (${r.title}): `, "") : "no estimate (not measurable)",
        e ? el("div", { class: "muted basis" }, e.basis) : ""),
      el("td", { class: "rating" }, el("span", { class: "print-only" }, scoreText(r.score)),
        el("span", { class: "no-print rating-controls" }, select, " ", save), " ", status));
  }));
}

// The shown run (parameters, who asked) and the session's other runs; the owner and
// the site's designated clinician may promote one of them to the clinical run.
function showRuns(s) {
  document.getElementById("run-facts").textContent = s.report.run ? s.report.run.words : "";
  const status = document.getElementById("promote-status");
  document.getElementById("other-runs").replaceChildren(...s.other_runs.map((run) => {
    const item = el("li", { "data-run": String(run.run_number) }, run.words,
      run.headline ? el("span", { class: "muted" }, ` ${run.headline.sentence}`) : "");
    if (s.may_promote) {
      const button = el("button", { type: "button", class: "secondary no-print promote",
                                    "data-run": String(run.run_number) },
        `Promote run ${run.run_number} to clinical run`);
      button.addEventListener("click", async () => {
        button.disabled = true;
        try {
          await api(`/api/v1/sessions/${sessionId}/runs/${run.run_number}/promote`, { method: "POST" });
          status.textContent = `Run ${run.run_number} is the clinical run.`;
          await load();
        } catch (e) {
          button.disabled = false;
          showError(status, e);
        }
      });
      item.append(" ", button);
    }
    return item;
  }));
}

async function showReport(s) {
  const r = s.report;
  report.hidden = false;
  showHeadline(s);
  showRuns(s);
  const ratings = showRatings(s);
  ratings.catch(() => {});  // reported where it is awaited, below
  summaryTable(r.summary);
  qualityList(r.quality_words);
  windowsByMethod = r.windows;
  if (!r.summary.some((m) => m.method === shownMethod)) shownMethod = r.summary[0]?.method ?? null;
  const group = document.getElementById("window-method");
  group.replaceChildren(...r.summary.map((m) => {
    const b = el("button", { type: "button", class: "tab", "data-method": m.method, "aria-pressed": "false" }, m.label);
    b.addEventListener("click", () => { shownMethod = m.method; windowTable(); });
    return b;
  }));
  windowTable();
  const figures = await api(`/api/v1/figures/sessions/${sessionId}`);
  const kinds = ["psd", "displacement", "alignment"];
  for (const kind of kinds) await drawFigure(document.getElementById(kind), figures[kind]);
  await markPlotsDrawn(kinds.length);
  await ratings;
}

// The alignment plot is drawn while its disclosure is closed: sized when it opens.
document.getElementById("technical").addEventListener("toggle", (event) => {
  if (event.target.open && window.Plotly) {
    for (const node of event.target.querySelectorAll(".js-plotly-plot")) window.Plotly.Plots.resize(node);
  }
});

let polling = false;
let notesShown = false;

async function load() {
  try {
    const { body: s, changed } = await apiPoll(`/api/v1/dashboard/sessions/${sessionId}`);
    if (!changed) {  // 304: nothing new since the last answer
      if (polling) setTimeout(load, POLL_MS);
      return;
    }
    document.getElementById("session-title").textContent = `Session of ${fmtDate(s.acquired_at)} · ${s.limb_label}`;
    document.title = `${s.external_id} ${fmtDate(s.acquired_at, false)} · Tremor clinic`;
    const link = document.getElementById("patient-link");
    link.href = `/patients/${s.patient_id}`;
    link.textContent = s.external_id;
    facts(s);
    printHeader(`Patient ${s.external_id} · session ${fmtDate(s.acquired_at)} · ${s.limb_label} · ${s.context.words}`);
    document.getElementById("compare-link").href = `/patients/${s.patient_id}?compare=${sessionId}`;
    showState(s);
    // the notes load beside the report's figures, not before them
    const notes = notesShown ? null : showNotes(sessionId);
    if (notes) notes.catch(() => {});  // reported where it is awaited, below
    notesShown = true;
    polling = s.status === "queued" || s.status === "processing";
    if (polling) {
      setTimeout(load, POLL_MS);
    } else if (s.report) {
      await showReport(s);
    } else {
      await markPlotsDrawn(0);
    }
    if (notes) await notes;
  } catch (e) {
    if (e.status === 404) {
      document.getElementById("session-title").textContent = "Session not found";
      state.replaceChildren(el("p", { class: "panel", role: "alert" }, "There is no such session at your site."));
    } else if (polling && e.status !== 401) {
      setTimeout(load, POLL_MS);  // a missed update while processing: ask again
    } else {
      showError(state, e);
    }
  }
}

document.getElementById("print").addEventListener("click", () => window.print());
noteForm(sessionId);

if (requireLogin()) {
  load();  // data requests start now, while plotly.js is still loading
}
