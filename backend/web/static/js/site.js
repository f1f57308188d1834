// Site: the facility's catalogue entry, its KPIs and zone KPIs (/api/v1/sites/kpis?facility=),
// its zones with links to their pages, and trends (mean over zones) of T, RH, VPD and CO2.
import { el, getJSON, num, pageData, query, showError } from "./api.js";
import { KPIS, headerText, zoneHref } from "./kpis.js";
import { climatePlots } from "./plots.js";

const page = pageData("site");

async function main() {
  if (!page) return;
  const id = page.facility;
  const win = query({ start: page.start, end: page.end });
  const enc = encodeURIComponent(id);
  const info = document.getElementById("site-info");
  let zones;
  try {
    const [facilities, zs] = await Promise.all([getJSON("/api/v1/facilities"), getJSON(`/api/v1/facilities/${enc}/zones`)]);
    zones = zs;
    const f = facilities.find((x) => x.id === id);
    if (f) {
      document.getElementById("site-name").textContent = f.name === f.id ? f.id : `${f.name} (${f.id})`;
      info.replaceChildren(el("p", { class: "note" }, `${f.kind}, climate zone ${f.climate_zone}, ${num(f.latitude_deg, 3)}°, ${num(f.longitude_deg, 3)}°, ${num(f.elevation_m, 0)} m, time zone ${f.timezone}`));
    }
  } catch (err) {
    showError(info, "Site catalogue", err);
    return;
  }
  const kbox = document.getElementById("site-kpis");
  const plots = document.getElementById("site-plots");
  const [kpis, trend] = await Promise.allSettled([
    getJSON(`/api/v1/sites/kpis?${query({ start: page.start, end: page.end, facility: id })}`),
    getJSON(`/ui/data/facilities/${enc}/trend?${win}`)]);
  let zk = new Map();
  if (kpis.status === "fulfilled") {
    const s = kpis.value.sites[0];
    zk = new Map(s.zone_kpis.map((z) => [z.zone, z]));
    kbox.classList.remove("note");
    kbox.replaceChildren(el("dl", { class: "kpis", id: "site-kpi-list" }, KPIS.map((k) => [el("dt", {}, headerText(k)), el("dd", { "data-kpi": k.key }, k.fmt(s[k.key]))])),
      s.notes.length ? el("details", {}, el("summary", {}, `${s.notes.length} notes`), el("ul", {}, s.notes.map((n) => el("li", {}, n)))) : "");
  } else {
    showError(kbox, "Site KPIs", kpis.reason);
  }
  const zkeys = ["energy_kwh_m2", "vpd_sigma_kpa", "vpd_in_band", "alarms", "downtime"];
  const zspecs = KPIS.filter((k) => zkeys.includes(k.key));
  const head = el("tr", {}, el("th", { scope: "col" }, "Zone"), el("th", { scope: "col", class: "num" }, "Floor area [m²]"), zspecs.map((k) => el("th", { scope: "col", class: "num" }, headerText(k))));
  const rows = zones.map((z) => el("tr", {}, el("th", { scope: "row" }, el("a", { href: zoneHref(id, z.key, win) }, z.name === z.key ? z.key : `${z.name} (${z.key})`)),
    el("td", { class: "num" }, num(z.floor_area_m2, 1)), zspecs.map((k) => el("td", { class: "num" }, zk.has(z.key) ? k.fmt(zk.get(z.key)[k.key]) : "–"))));
  document.getElementById("site-zones").replaceChildren(el("table", {}, el("thead", {}, head), el("tbody", {}, rows)));
  if (trend.status === "fulfilled") climatePlots(plots, trend.value, { height: 180 });
  else showError(plots, "Site trend", trend.reason);
}

main();
