// Zone: T, RH, VPD and CO2 (zone means of the window's rollups, /ui/data/zones/{id}/climate) and
// the zone's telemetry coverage in the window (/api/v1/zones/{id}/coverage).
import { getJSON, pageData, query, showError } from "./api.js";
import { climatePlots } from "./plots.js";

const page = pageData("zone");

async function main() {
  if (!page) return;
  const win = query({ start: page.start, end: page.end });
  const status = document.getElementById("zone-status");
  const cov = document.getElementById("zone-coverage");
  const [clim, coverage] = await Promise.allSettled([getJSON(`/ui/data/zones/${page.zoneId}/climate?${win}`),
    getJSON(`/api/v1/zones/${page.zoneId}/coverage?${win}`)]);
  if (coverage.status === "fulfilled") {
    const c = coverage.value;
    cov.textContent = `Telemetry covers ${(100 * c.covered_fraction).toFixed(1)} % of the window (${c.gaps.length} gaps).`;
  } else {
    showError(cov, "Coverage", coverage.reason);
  }
  if (clim.status === "rejected") {
    showError(status, "Zone telemetry", clim.reason);
    return;
  }
  const doc = clim.value;
  const pts = Object.entries(doc.points).map(([q, names]) => `${q}: ${names.join(", ") || "none"}`).join("; ");
  status.textContent = `${doc.t.length} buckets of ${doc.resolution} rollups from ${doc.start} to ${doc.end}; zone means of the points ${pts}. VPD from the mean T and RH of each bucket.`;
  climatePlots(document.getElementById("zone-plots"), doc, { height: 220 });
}

main();
