// Reading the JSON API and showing its answers: every page module goes through getJSON, so a
// failed call always ends in the same error panel with the API's own message.

/** An API call that failed: the URL, the HTTP status (0: no answer) and the API's message. */
export class ApiError extends Error {
  constructor(url, status, detail) {
    super(detail);
    this.url = url;
    this.status = status;
    this.detail = detail;
  }
}

/** The message of an error body: FastAPI's {"detail": "..."} or its validation list. */
export function detailOf(body, fallback) {
  if (body && typeof body.detail === "string") return body.detail;
  if (body && Array.isArray(body.detail)) {
    return body.detail.map((d) => {
      const where = (d.loc || []).filter((x) => x !== "query" && x !== "body" && x !== "path").join(".");
      const found = d.input === undefined ? "" : ` (found ${JSON.stringify(d.input)})`;
      return `${where ? where + ": " : ""}${d.msg}${found}`;
    }).join("; ");
  }
  return fallback;
}

/** fetch ``url`` and parse its JSON; throws ApiError with the API's message on failure. */
export async function getJSON(url, options = {}) {
  let response;
  try {
    response = await fetch(url, { credentials: "same-origin", headers: { accept: "application/json", ...(options.headers || {}) }, ...options });
  } catch (exc) {
    throw new ApiError(url, 0, `the server could not be reached (${exc.message})`);
  }
  const text = await response.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { body = null; }
  if (!response.ok) throw new ApiError(url, response.status, detailOf(body, text || response.statusText));
  return body;
}

/** POST ``data`` as JSON. */
export function postJSON(url, data) {
  return getJSON(url, { method: "POST", body: JSON.stringify(data), headers: { "content-type": "application/json" } });
}

/** An element: el("td", {class: "num"}, "1.5", otherNode). Text is never parsed as HTML. */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "dataset") Object.assign(node.dataset, v);
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined) continue;
    node.append(c instanceof Node ? c : String(c));
  }
  return node;
}

/** Replace ``where``'s content with an error panel: what failed, the status, the API's message. */
export function showError(where, what, err) {
  const status = err instanceof ApiError ? (err.status ? ` (HTTP ${err.status})` : "") : "";
  const url = err instanceof ApiError ? el("div", { class: "note" }, "Request: ", el("code", {}, err.url)) : null;
  const panel = el("div", { class: "error", role: "alert" }, el("strong", {}, `${what} failed${status}:`), " ",
    el("span", { class: "error-detail" }, err && err.message ? err.message : String(err)), url);
  where.replaceChildren(panel);
  return panel;
}

/** A number with ``digits`` decimals; "–" for null (no data). */
export function num(v, digits = 2) {
  return v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(digits);
}

/** A fraction as a percentage with one decimal. */
export function pct(v) {
  return v === null || v === undefined ? "–" : `${(100 * v).toFixed(1)} %`;
}

/** The query string of the non-empty entries of ``params`` (arrays repeat the key). */
export function query(params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) {
    if (v === null || v === undefined || v === "") continue;
    for (const x of Array.isArray(v) ? v : [v]) q.append(k, x);
  }
  return q.toString();
}

/** The page's data attributes of ``id`` (start, end, resolution, ...). */
export function pageData(id) {
  const node = document.getElementById(id);
  return node ? { node, ...node.dataset } : null;
}

/** showError, plus a log-in link when the API answered 401 (no or expired session). */
export function showRefusal(where, what, err) {
  const panel = showError(where, what, err);
  if (err instanceof ApiError && err.status === 401) {
    const here = window.location.pathname + window.location.search;
    panel.append(el("div", {}, el("a", { href: `/login?next=${encodeURIComponent(here)}` }, "Log in"), " to see this."));
  }
  return panel;
}

/** A table: ``heads`` (column titles), ``rows`` (lists of cells: text or nodes), optional id. */
export function table(heads, rows, attrs = {}) {
  return el("table", attrs, el("thead", {}, el("tr", {}, heads.map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, rows));
}

/** An ISO time as "YYYY-MM-DD HH:MM UTC". */
export function when(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? String(iso) : `${d.toISOString().slice(0, 16).replace("T", " ")} UTC`;
}

/** A JSON value for a table cell (numbers and strings as they are, the rest as JSON). */
export function show(v) {
  if (v === null || v === undefined) return "–";
  return typeof v === "string" || typeof v === "number" || typeof v === "boolean" ? String(v) : JSON.stringify(v);
}
