// Compare: the chosen sites' KPIs side by side (one column a site) and their trends overlaid,
// one plot per quantity (/api/v1/sites/kpis, /ui/data/facilities/{id}/trend).
import { el, getJSON, pageData, query, showError } from "./api.js";
import { KPIS, headerText, siteHref } from "./kpis.js";
import { linePlot } from "./plots.js";

const page = pageData("compare");

/** Align the sites' trends on the union of their times (null where a site has no bucket). */
function union(docs, key) {
  const t = [...new Set(docs.flatMap((d) => d.t))].sort((a, b) => a - b);
  const series = docs.map((d) => {
    const s = d.series.find((x) => x.key === key);
    const at = new Map(d.t.map((x, i) => [x, s.values[i]]));
    return { label: d.facility_id, values: t.map((x) => (at.has(x) ? at.get(x) : null)), unit: s.unit, title: s.label };
  });
  return { t, series };
}

async function main() {
  if (!page || !page.sites) return;
  const sites = page.sites.split(",").filter(Boolean);
  if (sites.length < 2) return;
  const win = query({ start: page.start, end: page.end });
  const status = document.getElementById("compare-status");
  let kpis, trends;
  try {
    [kpis, ...trends] = await Promise.all([getJSON(`/api/v1/sites/kpis?${win}`),
      ...sites.map((s) => getJSON(`/ui/data/facilities/${encodeURIComponent(s)}/trend?${win}`))]);
  } catch (err) {
    showError(status, "Comparison", err);
    return;
  }
  status.textContent = `${sites.length} sites, ${kpis.start} to ${kpis.end}`;
  const by = new Map(kpis.sites.map((s) => [s.facility_id, s]));
  const head = el("tr", {}, el("th", { scope: "col" }, "KPI"), sites.map((s) => el("th", { scope: "col", class: "num" }, el("a", { href: siteHref(s, win) }, s))));
  const rows = [
    el("tr", {}, el("th", { scope: "row" }, "Kind · climate · crop"), sites.map((s) => el("td", { class: "num" }, [by.get(s)?.kind, by.get(s)?.climate_zone, by.get(s)?.crop || "–"].join(" · ")))),
    ...KPIS.map((k) => el("tr", { "data-kpi": k.key }, el("th", { scope: "row" }, headerText(k)), sites.map((s) => el("td", { class: "num", "data-facility": s }, k.fmt(by.get(s)?.[k.key]))))),
  ];
  document.getElementById("compare-table").replaceChildren(el("table", { id: "compare-kpis" }, el("thead", {}, head), el("tbody", {}, rows)));
  const plots = document.getElementById("compare-plots");
  for (const key of ["vpd", "air_t", "air_rh", "co2"]) {
    const { t, series } = union(trends, key);
    linePlot(plots, { title: `${series[0].title} (${trends[0].resolution})`, unit: series[0].unit, t, series, height: 220, digits: key === "co2" ? 0 : 2 });
  }
}

main();
