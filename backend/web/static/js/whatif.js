// A what-if result (/api/v1/whatif/{id}): progress while it runs, then interval plots of current vs
// proposed (nominal member and ensemble band per metric), the time series of both arms (15-minute
// means from /api/v1/whatif/{id}/frames), the KPI table, the guardrail findings, the confidence and
// the command that opens the run in the 3D view (a separate program at the configured viewer URL).
import { el, getJSON, num, showRefusal, table } from "./api.js";

const section = document.getElementById("whatif");
const rid = Number(section.dataset.run);
const viewer = section.dataset.viewer;
const SVG = "http://www.w3.org/2000/svg";
/** Metrics plotted, in order (the result's names); the result has no air-T or CO₂ mean metric. */
const PLOTS = [["vpd_mean_kpa", "Mean VPD"], ["rh_mean_pct", "Mean RH"], ["vpd_sigma_kpa", "VPD σ (VPD − target)"],
  ["in_bounds_pct", "Time with T and RH in bounds"], ["total_kwh", "Energy"], ["hvac_kwh", "HVAC energy"],
  ["energy_cost", "Energy cost"], ["water_l", "Water"], ["yield_proxy_kg", "Yield proxy"]];
const COLORS = { current: "#4c6ef5", proposed: "#d9480f" };
/** Time series plotted (quantities of the run's frames): the mean over the run's zones, power summed. */
const MAX_BUCKETS = 200;
const SERIES = [["air_t", "Air temperature"], ["air_rh", "Relative humidity"], ["vpd", "VPD"], ["co2", "CO₂"],
  ["power", "Power, all equipment"]];

function svg(tag, attrs = {}, text) {
  const n = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, String(v));
  if (text !== undefined) n.textContent = text;
  return n;
}

function digits(span) {
  return span >= 100 ? 0 : span >= 1 ? 2 : 3;
}

/** One metric: a row per arm, its band as a thick line and the nominal value as a dot. */
export function intervalPlot(key, label, m) {
  const W = 440, H = 112, L = 78, R = 16;
  const arms = ["current", "proposed"];
  const xs = arms.flatMap((a) => [m[a].lo, m[a].hi, m[a].value]).filter((v) => v !== null && Number.isFinite(v));
  const fig = el("figure", { class: "plot interval", "data-metric": key });
  fig.append(el("figcaption", {}, `${label} [${m.unit}]`));
  if (!xs.length) {
    fig.append(el("div", { class: "empty" }, "no value (the run gave none)"));
    return fig;
  }
  let lo = Math.min(...xs), hi = Math.max(...xs);
  const pad = (hi - lo) * 0.08 || Math.abs(hi) * 0.05 || 1;
  lo -= pad; hi += pad;
  const x = (v) => L + ((v - lo) / (hi - lo)) * (W - L - R);
  const d = digits(hi - lo);
  const g = svg("svg", { viewBox: `0 0 ${W} ${H}`, width: W, height: H, role: "img",
    "aria-label": `${label}: ` + arms.map((a) => `${a} ${num(m[a].value, d)} (band ${num(m[a].lo, d)} to ${num(m[a].hi, d)}) ${m.unit}`).join("; ") });
  g.append(svg("line", { x1: L, x2: W - R, y1: H - 22, y2: H - 22, stroke: "#888" }));
  for (const v of [lo + pad, (lo + hi) / 2, hi - pad]) {
    g.append(svg("line", { x1: x(v), x2: x(v), y1: H - 22, y2: H - 18, stroke: "#888" }));
    g.append(svg("text", { x: x(v), y: H - 6, "text-anchor": "middle", "font-size": 11, fill: "#4d5d54" }, num(v, d)));
  }
  arms.forEach((a, i) => {
    const y = 22 + i * 34;
    g.append(svg("text", { x: L - 8, y: y + 4, "text-anchor": "end", "font-size": 12, fill: "#1b2a22" }, a));
    if (m[a].lo !== null && m[a].hi !== null) {
      g.append(svg("line", { x1: x(m[a].lo), x2: Math.max(x(m[a].hi), x(m[a].lo) + 2), y1: y, y2: y, stroke: COLORS[a], "stroke-width": 8,
        "stroke-linecap": "round", opacity: 0.45, class: `band band-${a}` }));
    }
    if (m[a].value !== null) g.append(svg("circle", { cx: x(m[a].value), cy: y, r: 5, fill: COLORS[a], class: `value value-${a}` }));
  });
  fig.append(g);
  return fig;
}

const cell = (e, d = 3) => e.value === null ? "–" : `${num(e.value, d)} [${num(e.lo, d)}, ${num(e.hi, d)}]`;

function kpis(metrics) {
  return table(["Metric", "Unit", "Better", "Current [band]", "Proposed [band]", "Difference [band]", "What"],
    Object.entries(metrics).map(([k, m]) => el("tr", { "data-metric": k }, el("th", { scope: "row" }, el("code", {}, k)),
      el("td", {}, m.unit), el("td", {}, m.better), el("td", { class: "num", "data-arm": "current" }, cell(m.current)),
      el("td", { class: "num", "data-arm": "proposed" }, cell(m.proposed)), el("td", { class: "num", "data-arm": "diff" }, cell(m.diff)),
      el("td", { class: "note" }, m.description))), { id: "kpi-table" });
}

function guardrails(g) {
  const head = el("p", { id: "guardrail-decision" }, g.accepted_l3 ? "Within the L3 guardrails." : `Outside the L3 guardrails: ${g.reason}`,
    g.exceeded && g.exceeded.length ? ` Exceeded: ${g.exceeded.join(", ")}.` : "");
  if (!g.findings || !g.findings.length) return [head, el("p", { class: "note" }, "No changed field.")];
  return [head, table(["Stage", "Field", "Current", "Proposed", "Limit", "Exceeds"], g.findings.map((f) => el("tr", { class: f.exceeds ? "bad" : "" },
    el("td", {}, f.stage || "–"), el("td", {}, el("code", {}, f.field)), el("td", {}, JSON.stringify(f.current)),
    el("td", {}, JSON.stringify(f.proposed)), el("td", {}, f.limit), el("td", {}, f.exceeds ? "yes" : "no"))), { id: "guardrail-table" })];
}

function confidence(c) {
  const dl = el("dl", { class: "kpis", id: "confidence" });
  for (const [k, v] of Object.entries(c || {})) dl.append(el("dt", {}, k), el("dd", { "data-field": k }, typeof v === "number" ? num(v, 3) : JSON.stringify(v)));
  return dl;
}

/** One arm's series per quantity over the run's zones: {t: [ns], y: {quantity: [value]}}. */
export function armSeries(frames, zones) {
  const pts = frames.points;
  const c = frames.columns;
  const times = [...new Set(c.t_ns)].sort((a, b) => a - b);
  const row = new Map(times.map((t, i) => [t, i]));
  const y = {}, n = {};
  for (const [q] of SERIES) { y[q] = new Array(times.length).fill(0); n[q] = new Array(times.length).fill(0); }
  for (let k = 0; k < c.point.length; k++) {
    const p = pts[c.point[k]];
    const q = p.quantity;
    if (!(q in y) || !zones.has(p.zone) || c.value[k] === null) continue;
    const i = row.get(c.t_ns[k]);
    y[q][i] += c.value[k];
    n[q][i] += 1;
  }
  for (const [q] of SERIES) {
    if (q === "power") {
      y[q] = y[q].map((v, i) => (n[q][i] ? v / 1000 : null)); // summed, in kW
    } else {
      y[q] = y[q].map((v, i) => (n[q][i] ? v / n[q][i] : null));
    }
  }
  const units = {};
  for (const p of pts) units[p.quantity] = p.unit;
  units.power = "kW";
  return { t: times, y, units };
}

function hhmm(ns) {
  return new Date(ns / 1e6).toISOString().slice(0, 16).replace("T", " ");
}

/** Current and proposed of one quantity over time: two lines. */
export function linePlot(key, label, arms, unit) {
  const W = 440, H = 150, L = 52, R = 12, T = 10, B = 24;
  const fig = el("figure", { class: "plot series", "data-quantity": key });
  fig.append(el("figcaption", {}, `${label} [${unit}]`));
  const t = arms.current.t;
  const vals = ["current", "proposed"].flatMap((a) => arms[a].y[key]).filter((v) => v !== null && Number.isFinite(v));
  if (t.length < 2 || !vals.length) {
    fig.append(el("div", { class: "empty" }, "no values in the run's series"));
    return fig;
  }
  let lo = Math.min(...vals), hi = Math.max(...vals);
  const pad = (hi - lo) * 0.06 || Math.abs(hi) * 0.05 || 1;
  lo -= pad; hi += pad;
  const x = (i) => L + (i / (t.length - 1)) * (W - L - R);
  const yy = (v) => T + (1 - (v - lo) / (hi - lo)) * (H - T - B);
  const d = digits(hi - lo);
  const mean = (a) => { const v = arms[a].y[key].filter((q) => q !== null); return v.reduce((s, q) => s + q, 0) / v.length; };
  const g = svg("svg", { viewBox: `0 0 ${W} ${H}`, width: W, height: H, role: "img",
    "aria-label": `${label} over the run: current mean ${num(mean("current"), d)}, proposed mean ${num(mean("proposed"), d)} ${unit}` });
  g.append(svg("line", { x1: L, x2: W - R, y1: H - B, y2: H - B, stroke: "#888" }));
  g.append(svg("line", { x1: L, x2: L, y1: T, y2: H - B, stroke: "#888" }));
  for (const v of [lo + pad, hi - pad]) {
    g.append(svg("text", { x: L - 6, y: yy(v) + 4, "text-anchor": "end", "font-size": 11, fill: "#4d5d54" }, num(v, d)));
  }
  g.append(svg("text", { x: L, y: H - 6, "font-size": 11, fill: "#4d5d54" }, hhmm(t[0])));
  g.append(svg("text", { x: W - R, y: H - 6, "text-anchor": "end", "font-size": 11, fill: "#4d5d54" }, hhmm(t[t.length - 1])));
  for (const a of ["current", "proposed"]) {
    const pts = arms[a].y[key].map((v, i) => (v === null ? null : `${x(i).toFixed(1)},${yy(v).toFixed(1)}`)).filter((p) => p);
    g.append(svg("polyline", { points: pts.join(" "), fill: "none", stroke: COLORS[a], "stroke-width": 1.5, class: `line line-${a}` }));
  }
  fig.append(g);
  return fig;
}

async function seriesPlots(run) {
  const where = document.getElementById("run-series");
  const r = run.result;
  if (!r.series) {
    where.replaceChildren(el("p", { class: "note", id: "series-missing" }, "This run has no stored time series (",
      r.series_error || "it ran before what-if runs kept them", "); run the what-if again to get them."));
    return;
  }
  let frames;
  try {
    frames = await Promise.all(["current", "proposed"].map((a) => getJSON(`/api/v1/whatif/${rid}/frames?arm=${a}&format=json&max_buckets=${MAX_BUCKETS}&${SERIES.map(([q]) => `quantity=${q}`).join("&")}`)));
  } catch (err) {
    showRefusal(where, "The run's time series", err);
    return;
  }
  const zones = new Set(r.zones);
  const arms = { current: armSeries(frames[0], zones), proposed: armSeries(frames[1], zones) };
  const t = arms.current.t;
  const minutes = t.length > 1 ? (t[1] - t[0]) / 6e10 : frames[0].whatif.period_s / 60;
  where.replaceChildren(el("p", { class: "note", id: "series-note" }, `${Math.round(minutes)}-minute means over zones ${r.zones.join(", ")} `,
    "(the nominal member; power summed over them): ", el("span", { style: `color:${COLORS.current}` }, "current"), ", ",
    el("span", { style: `color:${COLORS.proposed}` }, "proposed"), "."),
  el("div", { class: "plots" }, SERIES.map(([q, label]) => linePlot(q, label, arms, arms.current.units[q] || ""))));
}

function scene(run) {
  const note = el("p", { class: "note" }, "More about the 3D view: ", el("a", { href: "/ui/scene" }, "the 3D view page"), ".");
  const start = [el("p", {}, "The 3D view is a separate program (", el("code", {}, "canopy view"), "), not part of this server. Start it, then ",
    el("a", { href: `${viewer}/`, id: "viewer-link" }, `open it at ${viewer}`), " (set ", el("code", {}, "CANOPY_VIEWER_URL"),
    " when it runs elsewhere; the link answers only while it runs):")];
  if (run.result.series) {
    return [...start,
      el("pre", {}, el("code", { id: "viewer-command" }, `canopy view --facility ${run.facility_id} --whatif ${run.id} --api ${window.location.origin}`)),
      el("p", { class: "note" }, "It loads this run's stored series (", el("code", {}, run.result.series.sha256.slice(0, 12)), "…): the current recipe on the time slider, ",
        "the proposed one side by side (east of the facility) or, with ", el("code", {}, "--whatif-display difference"), ", as the colour of proposed − current VPD. ",
        "It reads the run with an API token: set ", el("code", {}, "CANOPY_TOKEN"), " (", el("code", {}, "canopy user token NAME --name view"), ") or pass ", el("code", {}, "--token"), "."),
      note];
  }
  const days = Math.min(Number(run.horizon_days), 30);
  return [...start,
    el("pre", {}, el("code", { id: "viewer-command" }, `canopy view --facility ${run.facility_id} --twin-days ${days} --seed ${run.seed}`)),
    el("p", { class: "note" }, "This run has no stored series, so the 3D view can only simulate the facility's twin with its spec recipe for the run's horizon and seed (at most 30 days); the proposed arm is not drawn. "),
    note];
}

function render(run) {
  const r = run.result;
  document.getElementById("run-status").replaceChildren(el("dl", { class: "kpis", id: "run-facts" },
    el("dt", {}, "Facility"), el("dd", {}, run.facility_id), el("dt", {}, "Proposal"),
    el("dd", {}, run.proposal_id ? el("a", { href: `/ui/proposals/${run.proposal_id}` }, `proposal ${run.proposal_id}`) : "–"),
    el("dt", {}, "Recipes"), el("dd", {}, `${r.current_recipe} → ${r.proposed_recipe} on zones ${r.zones.join(", ")}`),
    el("dt", {}, "Horizon, seed, members"), el("dd", {}, `${run.horizon_days} day, seed ${run.seed}, ${r.members} ensemble member(s)`),
    el("dt", {}, "Twin, calibration"), el("dd", {}, `${run.twin_version}, ${run.calibration_id === null ? "uncalibrated (spec) twin" : `calibration ${run.calibration_id}`}`)),
  el("ul", { class: "note" }, (r.notes || []).map((n) => el("li", {}, n))));
  const plotNote = r.members === 1 ? el("p", { class: "note", id: "band-note" }, "One ensemble member (the uncalibrated twin, or a calibration without members): each band is that member's value; a calibration with an ensemble gives wider bands.") : null;
  document.getElementById("run-plots").before(...(plotNote ? [plotNote] : []));
  document.getElementById("run-plots").replaceChildren(...PLOTS.filter(([k]) => r.metrics[k]).map(([k, label]) => intervalPlot(k, label, r.metrics[k])));
  document.getElementById("run-kpis").replaceChildren(kpis(r.metrics));
  document.getElementById("run-guardrails").replaceChildren(...guardrails(r.guardrails || {}));
  document.getElementById("run-confidence").replaceChildren(confidence(r.confidence));
  document.getElementById("run-scene").replaceChildren(...scene(run));
  document.getElementById("run-result").hidden = false;
  seriesPlots(run);
}

async function main() {
  const status = document.getElementById("run-status");
  const bar = document.getElementById("run-progress");
  for (let i = 0; i < 7200; i++) {
    let run;
    try {
      run = await getJSON(`/api/v1/whatif/${rid}`);
    } catch (err) {
      showRefusal(status, "What-if run", err);
      bar.hidden = true;
      return;
    }
    if (run.status === "done") {
      bar.hidden = true;
      render(run);
      return;
    }
    if (run.status === "failed") {
      bar.hidden = true;
      status.replaceChildren(el("div", { class: "error", role: "alert" }, `What-if run ${rid} failed: ${run.error}`));
      return;
    }
    bar.hidden = false;
    bar.value = run.progress || 0;
    status.replaceChildren(el("span", { class: "note" }, `What-if run ${rid}: ${run.status}, ${Math.round(100 * (run.progress || 0))} %`));
    await new Promise((r) => setTimeout(r, 500));
  }
  status.replaceChildren(el("div", { class: "error", role: "alert" }, "The run did not finish while this page waited; reload to see it."));
}

main();
