// Time-series plots with the vendored uPlot (static/vendor/uplot/README.md). Times are Unix
// seconds and shown in UTC, like the window form; a gap (null) is drawn as a break in the line.
import uPlot from "../vendor/uplot/uPlot.esm.js";
import { el } from "./api.js";

export const COLORS = ["#1d6b43", "#b45309", "#1f4e9c", "#a4161a", "#6b21a8", "#0e7490", "#4d7c0f", "#9d174d"];

const utc = (ts) => uPlot.tzDate(new Date(ts * 1e3), "Etc/UTC");

function hasData(series) {
  return series.some((s) => s.values.some((v) => v !== null && v !== undefined));
}

/**
 * Draw a line plot into ``container`` (appended): ``title``, ``unit`` (the y axis label),
 * ``t`` (Unix seconds) and ``series`` [{label, values}]. Returns the figure element.
 */
export function linePlot(container, { title, unit, t, series, height = 220, digits = 2 }) {
  const caption = unit ? `${title} [${unit}]` : title;
  const fig = el("figure", { class: "plot", "data-plot": title });
  fig.append(el("figcaption", {}, caption));
  container.append(fig);
  if (!t.length || !hasData(series)) {
    fig.append(el("p", { class: "empty" }, "No data in this window."));
    return fig;
  }
  const first = new Date(t[0] * 1e3).toISOString().slice(0, 16).replace("T", " ");
  const last = new Date(t[t.length - 1] * 1e3).toISOString().slice(0, 16).replace("T", " ");
  fig.setAttribute("aria-label", `${caption}: ${series.map((s) => s.label).join(", ")}; ${t.length} points from ${first} to ${last} UTC`);
  const width = Math.max(260, fig.clientWidth || container.clientWidth || 600);
  const opts = {
    width,
    height,
    tzDate: utc,
    scales: { x: { time: true } },
    series: [
      { label: "time (UTC)" },
      ...series.map((s, i) => ({
        label: s.label,
        stroke: s.color || COLORS[i % COLORS.length],
        width: 1.5,
        value: (u, v) => (v === null || v === undefined ? "–" : `${v.toFixed(digits)}${unit ? " " + unit : ""}`),
      })),
    ],
    axes: [{}, { label: unit || "", size: 60 }],
  };
  const plot = new uPlot(opts, [t, ...series.map((s) => s.values)], fig);
  if (typeof ResizeObserver !== "undefined") {
    const ro = new ResizeObserver(() => {
      const w = Math.max(260, fig.clientWidth);
      if (Math.abs(w - plot.width) > 4) plot.setSize({ width: w, height });
    });
    ro.observe(fig);
  }
  return fig;
}

/** One plot per series of a climate document ({t, series: [{key, label, unit, values}]}). */
export function climatePlots(container, doc, { height = 200, only = null } = {}) {
  for (const s of doc.series) {
    if (only && !only.includes(s.key)) continue;
    linePlot(container, { title: s.label, unit: s.unit, t: doc.t, series: [{ label: s.label, values: s.values }], height,
      digits: s.key === "co2" ? 0 : 2 });
  }
}
