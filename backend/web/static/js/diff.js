// A field-by-field recipe diff ([{path, old, new, change}] from the recipes and proposals routes) as a table.
import { el, show, table } from "./api.js";

export function diffTable(changes, id) {
  if (!changes || !changes.length) return el("p", { class: "note", id }, "No field differs.");
  return table(["Field", "Change", "Old", "New"], changes.map((c) => el("tr", { "data-path": c.path },
    el("th", { scope: "row" }, el("code", {}, c.path)), el("td", {}, c.change),
    el("td", { class: "old" }, show(c.old)), el("td", { class: "new" }, show(c.new)))), { id, class: "diff" });
}
