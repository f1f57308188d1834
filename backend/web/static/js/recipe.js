// One recipe: its versions (/api/v1/recipes/{id}/versions?body=true) with each version's stages,
// and the diff of two versions (/api/v1/recipes/{id}/diff?from=&to=).
import { el, getJSON, num, showRefusal, table, when } from "./api.js";
import { diffTable } from "./diff.js";

const section = document.getElementById("recipe");
const rid = section.dataset.recipe;

function stages(body) {
  return table(["Stage", "Days", "VPD day/night [kPa]", "T [°C]", "RH [%]", "Photoperiod [h]", "PPFD [µmol/m²/s]", "CO₂ [ppm]", "EC [mS/cm]", "Irrigation"],
    body.stages.map((s) => el("tr", {}, el("th", { scope: "row" }, s.name), el("td", { class: "num" }, String(s.duration_days)),
      el("td", { class: "num" }, `${num(s.vpd_day_kpa, 2)} / ${num(s.vpd_night_kpa, 2)}`),
      el("td", { class: "num" }, `${s.t_min_c}–${s.t_max_c}`), el("td", { class: "num" }, `${s.rh_min_pct}–${s.rh_max_pct}`),
      el("td", { class: "num" }, String(s.photoperiod_h)), el("td", { class: "num" }, String(s.ppfd_umol_m2_s)),
      el("td", { class: "num" }, String(s.co2_ppm)), el("td", { class: "num" }, String(s.ec_ms_cm)),
      el("td", {}, `${s.irrigation.events_per_day}/day × ${s.irrigation.volume_l_m2} L/m²`))));
}

async function versions(box) {
  const vs = await getJSON(`/api/v1/recipes/${encodeURIComponent(rid)}/versions?body=true`);
  box.replaceChildren(...vs.slice().reverse().map((v) => el("details", { "data-version": v.version, open: v === vs[vs.length - 1] },
    el("summary", {}, `Version ${v.version} · ${when(v.created_at)} · by ${v.created_by}`),
    el("div", { class: "table-wrap" }, stages(v.body)),
    el("p", { class: "note" }, `${v.body.rules.length} rule(s): `, v.body.rules.map((r) => JSON.stringify(r)).join("; ") || "none"))));
  return vs;
}

async function main() {
  const vbox = document.getElementById("recipe-versions");
  let vs;
  try {
    vs = await versions(vbox);
  } catch (err) {
    showRefusal(vbox, "Recipe versions", err);
    return;
  }
  const form = document.getElementById("diff-form");
  const from = section.dataset.from || (vs.length > 1 ? vs[vs.length - 2].version : "");
  const to = section.dataset.to || (vs.length > 1 ? vs[vs.length - 1].version : "");
  form.elements.from.value = from;
  form.elements.to.value = to;
  const dbox = document.getElementById("recipe-diff");
  if (!from || !to) {
    dbox.replaceChildren(el("p", { class: "note" }, "Only one version is stored."));
    return;
  }
  try {
    const d = await getJSON(`/api/v1/recipes/${encodeURIComponent(rid)}/diff?from=${from}&to=${to}`);
    dbox.replaceChildren(el("p", { class: "note" }, `Version ${d.from} → ${d.to}`), diffTable(d.diff, "version-diff"));
  } catch (err) {
    showRefusal(dbox, "Version diff", err);
  }
}

main();
