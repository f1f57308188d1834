// The KPIs the pages show, in one place: key (as in /api/v1/sites/kpis), label, unit, format.
import { num, pct } from "./api.js";

export const KPIS = [
  { key: "energy_kwh_m2", label: "Energy", unit: "kWh/m²", fmt: (v) => num(v, 2) },
  { key: "hvac_kwh_m2_per_1000dd", label: "HVAC energy", unit: "kWh/m² per 1000 DD", fmt: (v) => num(v, 2) },
  { key: "energy_cost_usd_m2", label: "Energy cost", unit: "USD/m²", fmt: (v) => num(v, 2) },
  { key: "water_l_m2", label: "Water", unit: "L/m²", fmt: (v) => num(v, 1) },
  { key: "vpd_sigma_kpa", label: "VPD σ", unit: "kPa", fmt: (v) => num(v, 3) },
  { key: "vpd_in_band", label: "VPD in band", unit: "", fmt: pct },
  { key: "recovery_min", label: "VPD recovery", unit: "min", fmt: (v) => num(v, 0) },
  { key: "alarms", label: "Alarms", unit: "", fmt: (v) => (v === null || v === undefined ? "–" : String(v)) },
  { key: "downtime", label: "Downtime", unit: "", fmt: pct },
];

export const headerText = (k) => (k.unit ? `${k.label} [${k.unit}]` : k.label);

/** Facility page URL (and of one of its zones). */
export const siteHref = (id, q) => `/ui/sites/${encodeURIComponent(id)}${q ? "?" + q : ""}`;
export const zoneHref = (id, zone, q) => `${siteHref(id)}/zones/${encodeURIComponent(zone)}${q ? "?" + q : ""}`;
