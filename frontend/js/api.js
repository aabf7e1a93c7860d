// Token handling and API calls shared by every page.
//
// The access token lives in sessionStorage (gone when the tab closes). Each page
// calls requireLogin() first: without a token, or once the token's `exp` has passed,
// the page goes back to the login page (remembering where it was). Any 401 from the
// API does the same. Every request goes to this origin only.
//
// While the page is in use (a key, a click, the wheel since the token was issued) the
// token is renewed when less than a third of its lifetime is left (POST /auth/renew,
// within the sign-in's maximum lifetime); an idle page shows a warning with "Stay
// signed in" a minute before the token ends. Drafts (draftField) live in
// sessionStorage too and survive the trip to the login page and back.

const TOKEN_KEY = "tremor.token";
const EXPIRES_KEY = "tremor.expires_ms";
const USER_KEY = "tremor.user";
const ISSUED_KEY = "tremor.issued_ms";
const DRAFT_PREFIX = "tremor.draft.";

export function saveToken(token, username) {
  sessionStorage.setItem(TOKEN_KEY, token);
  sessionStorage.setItem(EXPIRES_KEY, String(tokenExpiryMs(token)));
  sessionStorage.setItem(ISSUED_KEY, String(Date.now()));
  if (username !== undefined) sessionStorage.setItem(USER_KEY, username || "");
}

export function clearToken() {
  sessionStorage.removeItem(TOKEN_KEY);
  sessionStorage.removeItem(EXPIRES_KEY);
  sessionStorage.removeItem(USER_KEY);
  sessionStorage.removeItem(ISSUED_KEY);
}

// The JWT's `exp` claim in ms; 0 when it cannot be read (treated as expired).
export function tokenExpiryMs(token) {
  try {
    const payload = token.split(".")[1].replace(/-/g, "+").replace(/_/g, "/");
    const claims = JSON.parse(atob(payload.padEnd(payload.length + ((4 - (payload.length % 4)) % 4), "=")));
    return typeof claims.exp === "number" ? claims.exp * 1000 : 0;
  } catch (e) {
    return 0;
  }
}

// The page leaves for the login page once: a request that fails while it leaves (an
// answer to the token being revoked by a sign-out, say) must not start a second
// navigation, which would abort the first and lose its reason.
let leaving = false;
let signingOut = false;

export function backToLogin(reason) {
  clearToken();
  if (leaving || signingOut) return;
  leaveForLogin(reason);
}

function leaveForLogin(reason) {
  leaving = true;
  const here = location.pathname + location.search;
  const params = new URLSearchParams();
  if (here !== "/") params.set("next", here);
  if (reason) params.set("reason", reason);
  location.assign("/?" + params.toString());
}

// End the session on the server (its token stops working at once), then forget it here.
export async function signOut() {
  if (signingOut || leaving) return;
  signingOut = true;
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (token) {
    try {
      await fetch("/api/v1/auth/sign-out", {
        method: "POST", headers: { Authorization: "Bearer " + token }, credentials: "omit" });
    } catch (e) {
      // the server cannot be reached: the token still expires by itself
    }
  }
  // signing out on purpose leaves nothing behind, drafts neither
  for (const key of Object.keys(sessionStorage)) {
    if (key.startsWith(DRAFT_PREFIX)) sessionStorage.removeItem(key);
  }
  clearToken();
  leaveForLogin("signed-out");
}

// Call on every page but the login page: leaves for the login page when there is no
// valid token, and schedules the leave for the moment the token expires.
export function requireLogin() {
  const token = sessionStorage.getItem(TOKEN_KEY);
  const expires = Number(sessionStorage.getItem(EXPIRES_KEY) || 0);
  if (!token || Date.now() >= expires) {
    backToLogin(token ? "expired" : "");
    return false;
  }
  keepSignedIn();
  const who = document.getElementById("who");
  if (who) who.textContent = sessionStorage.getItem(USER_KEY) || "";
  const logout = document.getElementById("logout");
  if (logout) logout.addEventListener("click", signOut);
  return true;
}

// --- renewal while in use, the warning before the end
const CHECK_MS = 1000;
const WARN_BEFORE_MS = 60_000;
let lastActivity = 0;  // no use yet: opening a page is not using it
let renewing = null;

function tokenTimes() {
  return { expires: Number(sessionStorage.getItem(EXPIRES_KEY) || 0),
           issued: Number(sessionStorage.getItem(ISSUED_KEY) || 0) };
}

// A fresh token for this sign-in (resolves to true), or false when the server says no
// (the sign-in reached its maximum lifetime, or was ended): the page then leaves at expiry.
export function renewToken() {
  if (renewing) return renewing;
  const token = sessionStorage.getItem(TOKEN_KEY);
  renewing = fetch("/api/v1/auth/renew", { method: "POST", credentials: "omit",
    headers: { Authorization: "Bearer " + token, Accept: "application/json" } })
    .then(async (r) => {
      if (!r.ok) return false;
      const body = await r.json();
      saveToken(body.access_token);
      return true;
    })
    .catch(() => false)
    .finally(() => { renewing = null; hideWarning(); });
  return renewing;
}

function warning() {
  let box = document.getElementById("session-warning");
  if (!box) {
    const stay = el("button", { type: "button", id: "stay-signed-in" }, "Stay signed in");
    stay.addEventListener("click", () => { lastActivity = Date.now(); renewToken(); });
    box = el("div", { id: "session-warning", class: "session-warning no-print", role: "alert", hidden: true },
      el("span", { id: "session-warning-text" }), " ", stay);
    document.body.prepend(box);
  }
  return box;
}

function hideWarning() {
  const box = document.getElementById("session-warning");
  if (box) box.hidden = true;
}

let refused = false;

function checkSession() {
  const { expires, issued } = tokenTimes();
  const now = Date.now();
  if (now >= expires) { backToLogin("expired"); return; }
  const lifetime = Math.max(1, expires - issued);
  const used = lastActivity > issued;
  if (used && !refused && expires - now < lifetime / 3) {
    renewToken().then((ok) => { if (!ok) refused = true; });
    return;
  }
  if (expires - now <= WARN_BEFORE_MS) {
    const box = warning();
    const seconds = Math.max(0, Math.round((expires - now) / 1000));
    document.getElementById("session-warning-text").textContent = refused
      ? `Your sign-in ends in ${seconds} s and cannot be renewed: save your work; drafts are kept and come back after you sign in again.`
      : `Your sign-in ends in ${seconds} s. Drafts are kept and come back after you sign in again.`;
    document.getElementById("stay-signed-in").hidden = refused;
    box.hidden = false;
  }
}

function keepSignedIn() {
  // what a person does, not "scroll": a layout shift (the warning appearing) scrolls too
  for (const kind of ["keydown", "pointerdown", "wheel", "touchstart", "input"]) {
    window.addEventListener(kind, () => { lastActivity = Date.now(); }, { passive: true, capture: true });
  }
  setInterval(checkSession, CHECK_MS);
}

// A text field whose unsaved text is kept in sessionStorage under `key` and put back
// when the page opens again (after a re-sign-in too); clear() once it is saved.
export function draftField(field, key) {
  // one user's drafts are not another's who signs in in the same tab
  const name = `${DRAFT_PREFIX}${sessionStorage.getItem(USER_KEY) || ""}.${key}`;
  const kept = sessionStorage.getItem(name);
  if (kept && !field.value) field.value = kept;
  field.addEventListener("input", () => {
    if (field.value) sessionStorage.setItem(name, field.value); else sessionStorage.removeItem(name);
  });
  return { clear() { sessionStorage.removeItem(name); } };
}

export class ApiError extends Error {
  constructor(status, detail) {
    super(detail || `request failed (${status})`);
    this.status = status;
  }
}

// A request to this origin with the bearer token; the Response (any status but 401).
export async function apiFetch(path, options = {}) {
  if (!path.startsWith("/")) throw new Error("api() takes a path on this origin");
  const token = sessionStorage.getItem(TOKEN_KEY);
  const headers = Object.assign({ Accept: "application/json" }, options.headers || {});
  if (token) headers.Authorization = "Bearer " + token;
  const response = await fetch(path, Object.assign({}, options, { headers, credentials: "omit" }));
  if (response.status === 401) {
    backToLogin("expired");
    throw new ApiError(401, "signed out");
  }
  return response;
}

// The ApiError of a failed response, with the problem's detail when it has one.
async function apiError(response) {
  let detail = "";
  try {
    const body = await response.json();
    detail = body.detail || body.title || "";
  } catch (e) { /* not JSON */ }
  return new ApiError(response.status, detail);
}

// GET (or other) a JSON resource of this origin with the bearer token.
export async function api(path, options = {}) {
  const response = await apiFetch(path, options);
  if (!response.ok) throw await apiError(response);
  return response.json();
}

// GET a JSON resource the page polls, conditionally: the last answer's ETag goes with
// the request, and a 304 (nothing changed, no audit event written) gives back the body
// kept from that answer. Resolves to { body, changed }.
const polled = new Map();

export async function apiPoll(path) {
  const last = polled.get(path);
  const headers = last ? { "If-None-Match": last.etag } : {};
  const response = await apiFetch(path, { headers, cache: "no-store" });
  if (response.status === 304 && last) return { body: last.body, changed: false };
  if (!response.ok) throw await apiError(response);
  const body = await response.json();
  const etag = response.headers.get("ETag");
  if (etag) polled.set(path, { etag, body }); else polled.delete(path);
  return { body, changed: true };
}

// Small DOM helpers: text only (never innerHTML with data).
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === null || value === undefined || value === false) continue;
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children) {
    if (child === null || child === undefined) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

export function fmt(value, digits, unit) {
  if (value === null || value === undefined || Number.isNaN(value)) return "–";
  const text = value.toFixed(digits);
  return (Number(text) === 0 ? text.replace(/^-/, "") : text) + (unit ? " " + unit : "");  // no "-0.0"
}

// The medication state as every page names it (app/dashboard/context.py MEDICATION_WORDS).
export function medicationWords(state) {
  return { on: "medication ON", off: "medication OFF", unknown: "medication unknown" }[state] || `medication ${state}`;
}

export function fmtDate(iso, withTime = true) {
  if (!iso) return "–";
  const d = new Date(iso);
  const pad = (n) => String(n).padStart(2, "0");
  const day = `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}`;
  return withTime ? `${day} ${pad(d.getHours())}:${pad(d.getMinutes())}` : day;
}

export function showError(container, error) {
  container.replaceChildren(el("p", { class: "error", role: "alert", text: error.message || String(error) }));
}

// A status badge: words, not only colour.
export function statusBadge(status, words, isNew) {
  const label = isNew && status === "done" ? "New" : { queued: "Queued", processing: "Processing", done: "Analysed", failed: "Failed" }[status] || status;
  const cls = isNew && status === "done" ? "badge badge-new" : "badge badge-" + status;
  return el("span", { class: cls, title: words || label }, label);
}
