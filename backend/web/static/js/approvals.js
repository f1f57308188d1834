// The L4 queue (/api/v1/approvals/queue): simulated proposals the caller may approve, each with its
// facility, diff, twin evidence, confidence, proposer, age and the rule that would refuse it now.
import { el, getJSON, num, showRefusal, table } from "./api.js";
import { whatifSummary } from "./proposal-summary.js";

function age(iso) {
  const s = Math.max(0, (Date.now() - new Date(iso).getTime()) / 1000);
  return s < 3600 ? `${Math.round(s / 60)} min` : s < 86400 ? `${(s / 3600).toFixed(1)} h` : `${(s / 86400).toFixed(1)} days`;
}

async function main() {
  const status = document.getElementById("queue-status");
  let q;
  try {
    q = await getJSON("/api/v1/approvals/queue");
  } catch (err) {
    showRefusal(status, "Approval queue", err);
    return;
  }
  status.textContent = q.length ? `${q.length} proposal(s) wait for a decision.` : "Nothing waits for your approval.";
  document.getElementById("queue").replaceChildren(table(["#", "Facility", "Changes", "Twin evidence", "Confidence", "Proposer", "Age", "Blocked by"],
    q.map((p) => el("tr", { "data-proposal": p.id },
      el("th", { scope: "row" }, el("a", { href: `/ui/approvals/${p.id}` }, `Proposal ${p.id}`)),
      el("td", {}, p.facility_id),
      el("td", {}, el("ul", {}, p.diff.map((c) => el("li", {}, el("code", {}, c.path), ` ${JSON.stringify(c.old)} → ${JSON.stringify(c.new)}`)))),
      el("td", {}, whatifSummary(p.whatif), el("div", { class: "note" }, `${p.evidence.complete_cycles} documented cycle(s)`)),
      el("td", { class: "num", "data-field": "confidence" }, p.confidence === null || p.confidence === undefined ? "–" : num(p.confidence, 2)),
      el("td", {}, p.proposer), el("td", {}, age(p.created_at)),
      el("td", { class: p.blocked_by ? "bad" : "" }, p.blocked_by || "nothing: ready"))), { id: "queue-table" }));
}

main();
