// A what-if run in one line (the proposal page and the approval queue): key differences and confidence.
import { el, num } from "./api.js";

const KEY = [["energy_cost", "energy cost"], ["total_kwh", "energy"], ["vpd_sigma_kpa", "VPD σ"], ["in_bounds_pct", "time in bounds"]];

export function whatifSummary(w) {
  if (!w) return el("span", { class: "note" }, "no what-if run yet");
  const link = el("a", { href: `/ui/whatif/${w.id}` }, `what-if run ${w.id}`);
  if (w.status !== "done" || !w.result) return el("span", {}, link, ` ${w.status}${w.error ? `: ${w.error}` : ""}`);
  const m = w.result.metrics || {};
  const conf = w.result.confidence && w.result.confidence.score;
  return el("span", { class: "whatif-summary" }, link, ` (${w.horizon_days} day, seed ${w.seed}): `,
    KEY.filter(([k]) => m[k]).map(([k, label]) => `${label} ${m[k].diff.value >= 0 ? "+" : ""}${num(m[k].diff.value, 3)} ${m[k].unit}`).join(", "),
    conf === undefined ? "" : `; confidence ${num(conf, 2)}`);
}
