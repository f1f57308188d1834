// A proposal (/api/v1/proposals/{id}): its state and diff; the what-if launcher (POST .../simulate,
// then the run's progress from /api/v1/whatif/{run}); approve / reject with a reason; deploy and
// rollback with the edge's ack or refusal; the audit trail (/api/v1/audit?subject=proposal:{id}).
// Every rule is the API's: a refusal is shown with its message.
import { el, getJSON, postJSON, show, showRefusal, table, when } from "./api.js";
import { diffTable } from "./diff.js";
import { whatifSummary } from "./proposal-summary.js";

const section = document.getElementById("proposal");
const pid = Number(section.dataset.proposal);
const POLL_MS = 500;
const POLL_MAX = 7200; // polls of one run (an hour at 0.5 s) before the page stops and says so

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function info(p) {
  const dl = el("dl", { class: "kpis", id: "proposal-facts" });
  const row = (k, v, key) => dl.append(el("dt", {}, k), el("dd", { "data-field": key }, v));
  row("Facility", el("a", { href: `/ui/sites/${encodeURIComponent(p.facility_id)}` }, p.facility_id), "facility");
  row("State", el("strong", { class: `state-${p.state}`, id: "proposal-state" }, p.state), "state");
  row("Autonomy", p.autonomy, "autonomy");
  row("Base", el("a", { href: `/ui/recipes/${encodeURIComponent(p.base.recipe_id)}` }, `${p.base.recipe_id} v${p.base.version}`), "base");
  row("Proposer", p.proposer, "proposer");
  row("Created", when(p.created_at), "created");
  row("Updated", when(p.updated_at), "updated");
  row("Twin evidence", whatifSummary(p.whatif), "whatif");
  if (p.decided_by) row("Decided by", `${p.decided_by}: ${p.decision_reason || ""}`, "decision");
  if (p.ack) row("Edge ack", `${p.ack.accepted ? "accepted" : "refused"}${p.ack.reason ? `: ${p.ack.reason}` : ""}`, "ack");
  if (p.error) row("Last error", el("span", { class: "bad" }, p.error), "error");
  return dl;
}

async function audit() {
  const box = document.getElementById("proposal-audit");
  try {
    const d = await getJSON(`/api/v1/audit?subject=${encodeURIComponent(`proposal:${pid}`)}`);
    box.replaceChildren(table(["#", "Time", "Actor", "What", "Details"], d.entries.map((e) => el("tr", { "data-kind": e.kind },
      el("td", { class: "num" }, String(e.seq)), el("td", {}, when(e.t)), el("td", {}, e.actor), el("td", {}, e.kind),
      el("td", {}, el("code", { class: "payload" }, Object.entries(e.payload || {}).filter(([k]) => k !== "diff")
        .map(([k, v]) => `${k}=${show(v)}`).join(" · "))))), { id: "audit-table" }));
  } catch (err) {
    showRefusal(box, "Audit trail", err);
  }
}

let current = null;

async function load() {
  const box = document.getElementById("proposal-info");
  try {
    current = await getJSON(`/api/v1/proposals/${pid}`);
  } catch (err) {
    showRefusal(box, "Proposal", err);
    document.getElementById("proposal-diff").replaceChildren();
    return null;
  }
  box.replaceChildren(info(current));
  document.getElementById("proposal-diff").replaceChildren(diffTable(current.diff, "proposal-diff-table"));
  await audit();
  return current;
}

async function followRun(status, bar, previousId) {
  // the run row appears once the background task has started it; then its progress is polled
  let run = null;
  for (let i = 0; i < POLL_MAX; i++) {
    const p = await getJSON(`/api/v1/proposals/${pid}`);
    const w = p.whatif;
    if (w && w.id !== previousId) {
      run = await getJSON(`/api/v1/whatif/${w.id}`);
      bar.value = run.progress || 0;
      status.replaceChildren(el("span", { class: "note", id: "whatif-progress-text" }, `What-if run ${run.id}: ${run.status}, ${Math.round(100 * (run.progress || 0))} %`));
      if (run.status === "done" || run.status === "failed") break;
    } else if (p.state === "draft" && p.error) {
      throw new Error(p.error);
    }
    await sleep(POLL_MS);
  }
  if (!run || (run.status !== "done" && run.status !== "failed")) throw new Error("the run did not finish while this page waited; reload to see it");
  return run;
}

document.getElementById("whatif-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const form = event.target;
  const status = document.getElementById("whatif-status");
  const bar = document.getElementById("whatif-progress");
  const button = document.getElementById("whatif-btn");
  const days = Number(form.elements.days.value);
  const seed = Number(form.elements.seed.value);
  if (!(days > 0)) {
    status.replaceChildren(el("div", { class: "error", role: "alert" }, `days: expected a horizon > 0 day, found ${JSON.stringify(form.elements.days.value)}`));
    form.elements.days.focus();
    return;
  }
  button.disabled = true;
  const previousId = current && current.whatif ? current.whatif.id : null;
  try {
    await postJSON(`/api/v1/proposals/${pid}/simulate`, { days, seed: Number.isInteger(seed) ? seed : form.elements.seed.value });
    bar.hidden = false;
    bar.value = 0;
    status.replaceChildren(el("span", { class: "note" }, "What-if started…"));
    const run = await followRun(status, bar, previousId);
    await load();
    status.replaceChildren(run.status === "done"
      ? el("p", { id: "whatif-done" }, `What-if run ${run.id} is done: `, el("a", { href: `/ui/whatif/${run.id}`, id: "whatif-result-link" }, "see its result"))
      : el("div", { class: "error", role: "alert" }, `What-if run ${run.id} failed: ${run.error}`));
    bar.value = 1;
  } catch (err) {
    showRefusal(status, "What-if", err);
  } finally {
    button.disabled = false;
  }
});

document.getElementById("decide-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const action = event.submitter ? event.submitter.value : "approve";
  const status = document.getElementById("decide-status");
  const reason = event.target.elements.reason.value;
  try {
    const p = await postJSON(`/api/v1/proposals/${pid}/${action}`, { reason });
    await load();
    status.replaceChildren(el("p", { id: "decide-done" }, `Proposal ${p.id} is ${p.state} (by ${p.decided_by}).`));
  } catch (err) {
    showRefusal(status, action === "approve" ? "Approval" : "Rejection", err);
    event.target.elements.reason.focus();
  }
});

document.getElementById("deploy-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const action = event.submitter ? event.submitter.value : "deploy";
  const f = event.target.elements;
  const status = document.getElementById("deploy-status");
  const timeout_s = Number(f.timeout_s.value);
  status.replaceChildren(el("span", { class: "note" }, `${action === "deploy" ? "Deploying" : "Rolling back"}: waiting up to ${timeout_s} s for the edge's acknowledgement…`));
  try {
    const body = action === "deploy" ? { timeout_s } : { timeout_s, reason: f.rollback_reason.value };
    const p = await postJSON(`/api/v1/proposals/${pid}/${action}`, body);
    await load();
    status.replaceChildren(el("p", { id: "deploy-done" }, `Proposal ${p.id} is ${p.state}; the edge ${p.ack && p.ack.accepted ? "accepted" : "answered"}: ${p.ack ? JSON.stringify(p.ack) : "–"}`));
  } catch (err) {
    showRefusal(status, action === "deploy" ? "Deployment" : "Rollback", err);
    await load();
  }
});

load();
