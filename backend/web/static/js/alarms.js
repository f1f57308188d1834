// Alarms: anomaly alarms counted by category (/api/v1/anomalies/summary) and the alarm list
// (/api/v1/alarms) with the page's filters passed to the API as given. A drift alarm (source
// "drift") belongs to the facility, not a zone: its zone cell says so, its value is the live KPI
// against the predicted band, and while its proposal is deployed it links to the rollback.
import { el, getJSON, num, query, showError } from "./api.js";
import { zoneHref } from "./kpis.js";

const FILTERS = ["facility", "zone", "state", "source", "category", "acknowledged", "start", "end", "limit"];
const section = document.getElementById("alarms");

function summary(doc, facility) {
  const link = (cat) => `/ui/alarms?${query({ facility, source: "anomaly", category: cat })}`;
  const rows = Object.entries(doc.categories).map(([cat, c]) => el("tr", { "data-category": cat },
    el("th", { scope: "row" }, el("a", { href: link(cat) }, cat)), el("td", { class: "num" }, String(c.total)),
    el("td", { class: "num" }, String(c.active)), el("td", { class: "num" }, String(c.unacknowledged))));
  return el("table", { id: "anomaly-summary" },
    el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Category"), el("th", { scope: "col", class: "num" }, "Total"),
      el("th", { scope: "col", class: "num" }, "Active"), el("th", { scope: "col", class: "num" }, "Unacknowledged"))),
    el("tbody", {}, rows),
    el("tfoot", {}, el("tr", {}, el("th", { scope: "row" }, "All"), el("td", { class: "num" }, String(doc.total)),
      el("td", { class: "num" }, String(doc.active)), el("td", { class: "num" }, String(doc.unacknowledged)))));
}

function what(a) {
  if (a.source === "rule") return `${a.rule_name}: ${a.point_name} ${a.limit_crossed} limit ${num(a.limit_value, 2)} ${a.unit}`;
  const text = `${a.category}: ${a.explanation || a.detector}`;
  if (a.source !== "drift" || !a.rollback) return text;
  return [text, " ", el("a", { href: `/ui/approvals/${a.rollback.proposal_id}`, "data-rollback": String(a.rollback.proposal_id) },
    `roll back proposal ${a.rollback.proposal_id}`)];
}

function value(a) {
  if (a.source === "rule") return `${num(a.peak, 2)} ${a.unit}`;
  if (a.source === "drift") {
    const ev = a.evidence || {};
    const [lo, hi] = ev.predicted_band || [null, null];
    return `${num(ev.live, 2)} ${ev.unit || ""} vs [${num(lo, 2)}, ${num(hi, 2)}]`;
  }
  return `score ${num(a.score, 2)} > ${num(a.threshold, 2)}`;
}

function list(alarms) {
  const head = el("tr", {}, ["Start (UTC)", "End", "Site", "Zone", "Source", "What", "Severity", "Value", "Acknowledged"].map((h) => el("th", { scope: "col" }, h)));
  const rows = alarms.map((a) => el("tr", { "data-alarm": a.id },
    el("td", {}, a.start.replace("T", " ").replace("Z", "")),
    el("td", {}, a.end ? a.end.replace("T", " ").replace("Z", "") : "active"),
    el("td", {}, el("a", { href: `/ui/sites/${encodeURIComponent(a.facility_id)}` }, a.facility_id)),
    el("td", {}, a.zone_key == null ? "whole facility" : el("a", { href: zoneHref(a.facility_id, a.zone_key) }, a.zone_key)),
    el("td", {}, a.source),
    el("td", {}, what(a)),
    el("td", {}, a.severity),
    el("td", { class: "num" }, value(a)),
    el("td", {}, a.acknowledged_at ? `by ${a.ack_by}` : "no")));
  return el("table", { id: "alarm-table" }, el("thead", {}, head), el("tbody", {}, rows));
}

async function main() {
  if (!section) return;
  const here = new URLSearchParams(window.location.search);
  const params = {};
  for (const k of FILTERS) params[k] = here.get(k) || "";
  if (!params.limit) params.limit = "200";
  const sbox = document.getElementById("alarm-summary");
  const status = document.getElementById("alarm-status");
  const [sum, alarms] = await Promise.allSettled([getJSON(`/api/v1/anomalies/summary?${query({ facility: params.facility })}`),
    getJSON(`/api/v1/alarms?${query(params)}`)]);
  if (sum.status === "fulfilled") sbox.replaceChildren(summary(sum.value, params.facility));
  else showError(sbox, "Anomaly summary", sum.reason);
  if (alarms.status === "rejected") {
    showError(status, "Alarm list", alarms.reason);
    return;
  }
  status.textContent = alarms.value.length ? `${alarms.value.length} alarms, newest first${alarms.value.length >= Number(params.limit) ? ` (the first ${params.limit})` : ""}` : "No alarm matches these filters.";
  document.getElementById("alarm-list").replaceChildren(list(alarms.value));
}

main();
