// Token handling and API calls shared by every page.
//
// The access token lives in sessionStorage (gone when the tab closes). Each page
// calls requireLogin() first: without a token, or once the token's `exp` has passed,
// the page goes back to the login page (remembering where it was). Any 401 from the
// API does the same. Every request goes to this origin only.

const TOKEN_KEY = "tremor.token";
const EXPIRES_KEY = "tremor.expires_ms";
const USER_KEY = "tremor.user";

export function saveToken(token, username) {
  sessionStorage.setItem(TOKEN_KEY, token);
  sessionStorage.setItem(EXPIRES_KEY, String(tokenExpiryMs(token)));
  sessionStorage.setItem(USER_KEY, username || "");
}

export function clearToken() {
  sessionStorage.removeItem(TOKEN_KEY);
  sessionStorage.removeItem(EXPIRES_KEY);
  sessionStorage.removeItem(USER_KEY);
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

export function backToLogin(reason) {
  clearToken();
  const here = location.pathname + location.search;
  const params = new URLSearchParams();
  if (here !== "/") params.set("next", here);
  if (reason) params.set("reason", reason);
  location.assign("/?" + params.toString());
}

// End the session on the server (its token stops working at once), then forget it here.
export async function signOut() {
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (token) {
    try {
      await fetch("/api/v1/auth/sign-out", {
        method: "POST", headers: { Authorization: "Bearer " + token }, credentials: "omit" });
    } catch (e) {
      // the server cannot be reached: the token still expires by itself
    }
  }
  backToLogin("signed-out");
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
  setTimeout(() => backToLogin("expired"), Math.max(0, expires - Date.now()));
  const who = document.getElementById("who");
  if (who) who.textContent = sessionStorage.getItem(USER_KEY) || "";
  const logout = document.getElementById("logout");
  if (logout) logout.addEventListener("click", signOut);
  return true;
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
