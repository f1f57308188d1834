// Fleet: every site's KPIs with its rank, peer group and reasons (/api/v1/sites/kpis and
// /ranking), then a small trend per site (/ui/data/facilities/{id}/trend) with drill-down links.
import { el, getJSON, num, pageData, query, showError } from "./api.js";
import { KPIS, headerText, siteHref, zoneHref } from "./kpis.js";
import { linePlot } from "./plots.js";

const page = pageData("fleet");

function table(sites, ranking, win) {
  const rank = new Map(ranking.ranking.map((r) => [r.facility_id, r]));
  const rows = [...sites].sort((a, b) => (rank.get(a.facility_id)?.rank ?? 1e9) - (rank.get(b.facility_id)?.rank ?? 1e9)
    || a.facility_id.localeCompare(b.facility_id));
  const head = el("tr", {}, el("th", { scope: "col", class: "num" }, "Rank"), el("th", { scope: "col" }, "Site (kind · climate · crop)"),
    el("th", { scope: "col", class: "num" }, "Score"),
    KPIS.map((k) => el("th", { scope: "col", class: "num" }, headerText(k))),
    el("th", { scope: "col" }, "Peer group"), el("th", { scope: "col" }, "Reasons"));
  const body = rows.map((s) => {
    const r = rank.get(s.facility_id);
    const peers = r ? `${r.peer_group.level}: ${r.peer_group.peers.join(", ") || "none"}` : "no data in window";
    return el("tr", { "data-facility": s.facility_id },
      el("td", { class: "num" }, r ? String(r.rank) : "–"),
      el("th", { scope: "row" }, el("a", { href: siteHref(s.facility_id, win) }, s.facility_id),
        el("div", { class: "note" }, [s.kind, s.climate_zone, s.crop || "–"].join(" · "))),
      el("td", { class: "num" }, r ? num(r.score, 2) : "–"),
      KPIS.map((k) => el("td", { class: "num", "data-kpi": k.key }, k.fmt(s[k.key]))),
      el("td", { class: "peers" }, peers),
      el("td", { class: "reasons" }, r && r.reasons.length
        ? el("details", {}, el("summary", {}, `behind on ${r.behind_on.length}`), el("ul", {}, r.reasons.map((x) => el("li", {}, x))))
        : "–"));
  });
  return el("table", { id: "fleet-kpis" }, el("caption", { class: "note" }, `KPIs of ${ranking.start} to ${ranking.end}`),
    el("thead", {}, head), el("tbody", {}, body));
}

/** A site's card: its trend (VPD and air T, mean over zones) and links to the site and its zones. */
async function card(cards, f, win) {
  const box = el("div", { class: "trend" });
  const article = el("article", { class: "card", "data-facility": f.id },
    el("h3", {}, el("a", { href: siteHref(f.id, win) }, f.id)), box);
  cards.append(article);
  try {
    const doc = await getJSON(`/ui/data/facilities/${encodeURIComponent(f.id)}/trend?${win}`);
    const vpd = doc.series.find((s) => s.key === "vpd");
    const t = doc.series.find((s) => s.key === "air_t");
    linePlot(box, { title: `VPD (${doc.resolution})`, unit: vpd.unit, t: doc.t, series: [{ label: "VPD", values: vpd.values }], height: 120 });
    linePlot(box, { title: `Air temperature (${doc.resolution})`, unit: t.unit, t: doc.t, series: [{ label: "air T", values: t.values }], height: 120 });
    article.append(el("details", {}, el("summary", {}, `${doc.zone_keys.length} zones`),
      el("ul", {}, doc.zone_keys.map((z) => el("li", {}, el("a", { href: zoneHref(f.id, z, win) }, z))))));
  } catch (err) {
    showError(box, `Trend of ${f.id}`, err);
  }
}

async function kpiTable(win) {
  const status = document.getElementById("fleet-status");
  const [kpis, ranking] = await Promise.allSettled([getJSON(`/api/v1/sites/kpis?${win}`), getJSON(`/api/v1/sites/ranking?${win}`)]);
  if (kpis.status === "rejected" || ranking.status === "rejected") {
    const err = kpis.status === "rejected" ? kpis.reason : ranking.reason;
    showError(status, kpis.status === "rejected" ? "Site KPIs" : "Site ranking", err);
    return;
  }
  const sites = kpis.value.sites;
  status.textContent = sites.length ? `${sites.length} sites, ${kpis.value.minutes} minutes` : "No facility is registered.";
  const notes = kpis.value.notes || [];
  if (sites.length && notes.length) {
    // a long window: the KPIs come from the hourly rollups (recovery needs minutes), said here
    status.append(el("div", { class: "note", id: "fleet-window-note" }, notes.join("; "), "."));
  }
  document.getElementById("fleet-table").replaceChildren(table(sites, ranking.value, win));
  document.getElementById("fleet-method").textContent = ranking.value.method;
}

async function trends(win) {
  const cards = document.getElementById("fleet-trends");
  let facilities;
  try {
    facilities = await getJSON("/api/v1/facilities");
  } catch (err) {
    showError(cards, "Facility list", err);
    return;
  }
  await Promise.all(facilities.map((f) => card(cards, f, win)));
}

async function main() {
  if (!page) return;
  const win = query({ start: page.start, end: page.end });
  // the trends read rollups and come quickly; the KPIs take longer: neither waits for the other
  await Promise.all([kpiTable(win), trends(win)]);
}

main();
