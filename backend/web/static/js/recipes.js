// Recipes: recipe ids with their latest version (/api/v1/recipes), each facility's current recipe
// (/api/v1/facilities/{id}/recipe; a role on the facility needed) with a link to the editor, and the
// proposals in the caller's scope (/api/v1/proposals).
import { el, getJSON, showRefusal, table, when } from "./api.js";

async function recipeList(box) {
  try {
    const rs = await getJSON("/api/v1/recipes");
    box.replaceChildren(rs.length ? table(["Recipe", "Crop", "Latest version", "Versions", "Updated"],
      rs.map((r) => el("tr", { "data-recipe": r.recipe_id },
        el("th", { scope: "row" }, el("a", { href: `/ui/recipes/${encodeURIComponent(r.recipe_id)}` }, r.recipe_id)),
        el("td", {}, r.crop), el("td", { class: "num" }, String(r.latest_version)),
        el("td", { class: "num" }, String(r.versions)), el("td", {}, when(r.updated_at)))), { id: "recipe-table" })
      : el("p", { class: "note" }, "No recipe is stored yet (canopy recipe import)."));
  } catch (err) {
    showRefusal(box, "Recipe list", err);
  }
}

async function facilityRow(fid) {
  const cells = [el("th", { scope: "row" }, el("a", { href: `/ui/sites/${encodeURIComponent(fid)}` }, fid))];
  try {
    const d = await getJSON(`/api/v1/facilities/${encodeURIComponent(fid)}/recipe`);
    const cur = d.current;
    cells.push(el("td", {}, cur ? el("a", { href: `/ui/recipes/${encodeURIComponent(cur.recipe_id)}` }, `${cur.recipe_id} v${cur.version}`) : "none assigned"),
      el("td", {}, cur ? el("a", { href: `/ui/facilities/${encodeURIComponent(fid)}/propose`, class: "button" }, "Propose a change") : "–"));
  } catch (err) {
    const td = el("td", { colspan: 2 });
    showRefusal(td, `Recipe of ${fid}`, err);
    cells.push(td);
  }
  return el("tr", { "data-facility": fid }, cells);
}

async function facilities(box) {
  const ids = (box.dataset.facilities || "").split(" ").filter(Boolean);
  if (!ids.length) return;
  const rows = await Promise.all(ids.map(facilityRow));
  box.replaceChildren(table(["Facility", "Current recipe", ""], rows, { id: "facility-table" }));
}

async function proposals(box) {
  try {
    const ps = await getJSON("/api/v1/proposals");
    box.replaceChildren(ps.length ? table(["#", "Facility", "State", "Autonomy", "Base", "Changes", "Proposer", "Updated"],
      ps.slice().reverse().map((p) => el("tr", { "data-proposal": p.id },
        el("th", { scope: "row" }, el("a", { href: `/ui/proposals/${p.id}` }, String(p.id))), el("td", {}, p.facility_id),
        el("td", { class: `state-${p.state}` }, p.state), el("td", {}, p.autonomy), el("td", {}, `${p.base.recipe_id} v${p.base.version}`),
        el("td", { class: "num" }, String(p.diff.length)), el("td", {}, p.proposer), el("td", {}, when(p.updated_at)))), { id: "proposal-table" })
      : el("p", { class: "note" }, "No proposal in your scope."));
  } catch (err) {
    showRefusal(box, "Proposal list", err);
  }
}

recipeList(document.getElementById("recipe-list"));
facilities(document.getElementById("facility-recipes"));
proposals(document.getElementById("proposal-list"));
