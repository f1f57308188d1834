// The recipe editor: the facility's current recipe (/api/v1/facilities/{id}/recipe) as a form, sent
// as a proposal (POST /api/v1/facilities/{id}/proposals). The server validates it; each line of its
// message that names a field ("stages[1].vpd_day_kpa: ...") is shown next to that field.
import { ApiError, el, getJSON, postJSON, showRefusal } from "./api.js";

const section = document.getElementById("propose");
const fid = section.dataset.facility;
const form = document.getElementById("recipe-form");
const status = document.getElementById("propose-status");

/** Stage fields the editor shows: [key, label, step]; other fields of a stage are kept as they are. */
const STAGE_FIELDS = [
  ["duration_days", "Duration [day]", "1"], ["vpd_day_kpa", "VPD day [kPa]", "0.01"],
  ["vpd_night_kpa", "VPD night [kPa]", "0.01"], ["t_min_c", "T min [°C]", "0.1"], ["t_max_c", "T max [°C]", "0.1"],
  ["rh_min_pct", "RH min [%]", "1"], ["rh_max_pct", "RH max [%]", "1"], ["photoperiod_h", "Photoperiod [h]", "0.5"],
  ["ppfd_umol_m2_s", "Light PPFD [µmol/m²/s]", "1"], ["co2_ppm", "CO₂ [ppm]", "10"], ["ec_ms_cm", "EC [mS/cm]", "0.1"],
  ["irrigation.events_per_day", "Irrigation events [per day]", "1"], ["irrigation.volume_l_m2", "Irrigation volume [L/m²]", "0.1"],
];

let base = null;
let n = 0;

function field(path, label, value, attrs = {}) {
  const id = `f${n++}`;
  return el("div", { class: "field" }, el("label", { for: id }, label),
    el("input", { id, name: path, "data-path": path, value: value ?? "", "aria-describedby": `${id}-err`, ...attrs }),
    el("div", { class: "field-error", id: `${id}-err`, "data-error-for": path, role: "alert", hidden: true }));
}

function get(obj, path) {
  return path.split(".").reduce((o, k) => (o == null ? undefined : o[k]), obj);
}

function build(recipe) {
  document.getElementById("recipe-head").replaceChildren(el("fieldset", { "data-path": "" }, el("legend", {}, "Recipe"),
    field("id", "Id (fixed: a proposal changes the facility's recipe)", recipe.id, { readonly: true }),
    field("crop", "Crop", recipe.crop), field("source", "Source", recipe.source || "", { size: 60 })));
  document.getElementById("recipe-stages").replaceChildren(...recipe.stages.map((s, i) => el("fieldset",
    { "data-path": `stages[${i}]`, class: "stage" },
    el("legend", {}, `Stage ${i + 1}: ${s.name}`),
    field(`stages[${i}].name`, "Name", s.name),
    STAGE_FIELDS.map(([k, label, step]) => field(`stages[${i}].${k}`, label, get(s, k), { type: "number", step: "any", "data-step": step })),
    el("div", { class: "field-error", "data-error-for": `stages[${i}]`, role: "alert", hidden: true }))));
  document.getElementById("rules-json").value = JSON.stringify(recipe.rules, null, 1);
}

function set(obj, path, value) {
  const keys = path.replace(/\[(\d+)\]/g, ".$1").split(".");
  let o = obj;
  for (const k of keys.slice(0, -1)) o = o[k];
  o[keys[keys.length - 1]] = value;
}

function collect() {
  const body = structuredClone(base);
  for (const input of form.querySelectorAll("input[data-path]")) {
    const v = input.value.trim();
    if (input.type === "number") set(body, input.dataset.path, v === "" ? null : Number(v));
    else set(body, input.dataset.path, v);
  }
  const rules = document.getElementById("rules-json").value;
  try {
    body.rules = JSON.parse(rules);
  } catch (exc) {
    return { error: ["rules", `expected a JSON list of rules, found text that is not JSON (${exc.message})`] };
  }
  return { body };
}

function clearErrors() {
  for (const e of form.querySelectorAll(".field-error")) { e.hidden = true; e.textContent = ""; }
  for (const i of form.querySelectorAll("[aria-invalid]")) i.removeAttribute("aria-invalid");
}

/** "stages[1].irrigation.volume_l_m2" → "stages[1].irrigation" → "stages[1]" → "stages" → "". */
function parent(p) {
  if (p.endsWith("]")) return p.replace(/\[\d+\]$/, "");
  const i = p.lastIndexOf(".");
  return i > 0 ? p.slice(0, i) : "";
}

/** Put ``message`` next to the field ``path`` names (or its nearest enclosing part); false if none. */
function markField(path, message) {
  let p = path.replace(/^proposed\.?/, "");
  while (p) {
    const box = form.querySelector(`.field-error[data-error-for="${CSS.escape(p)}"]`);
    if (box) {
      box.textContent = box.textContent ? `${box.textContent}; ${message}` : message;
      box.hidden = false;
      const input = form.querySelector(`[data-path="${CSS.escape(p)}"]:is(input, textarea)`);
      if (input) input.setAttribute("aria-invalid", "true");
      return true;
    }
    p = parent(p);
  }
  return false;
}

/** The server's message, line by line: "path: text" lines are shown at their field. */
function showFieldErrors(detail) {
  let marked = 0;
  for (const line of String(detail).split(/\n|; (?=[a-z_]+(?:\[\d+\])?[.:])/)) {
    const m = /^\s*([A-Za-z_][\w.[\]]*): (.+)$/.exec(line);
    if (m && m[1] !== "proposed" && markField(m[1], m[2])) marked++;
  }
  return marked;
}

form.addEventListener("submit", async (event) => {
  event.preventDefault();
  clearErrors();
  const { body, error } = collect();
  if (error) {
    markField(error[0], error[1]);
    status.replaceChildren(el("div", { class: "error", role: "alert" }, `${error[0]}: ${error[1]}`));
    return;
  }
  const button = document.getElementById("propose-submit");
  button.disabled = true;
  status.replaceChildren(el("span", { class: "note" }, "Sending the proposal…"));
  try {
    const p = await postJSON(`/api/v1/facilities/${encodeURIComponent(fid)}/proposals`,
      { proposed: body, autonomy: form.elements.autonomy.value, note: form.elements.note.value });
    window.location.assign(`/ui/proposals/${p.id}`);
  } catch (err) {
    const panel = showRefusal(status, "Proposal", err);
    if (err instanceof ApiError && err.status === 422) {
      const k = showFieldErrors(err.detail);
      panel.append(el("div", { class: "note" }, k ? `${k} message(s) shown at their field below.` : "The message names no single field."));
      const first = form.querySelector("[aria-invalid]");
      if (first) first.focus();
    }
  } finally {
    button.disabled = false;
  }
});

async function main() {
  try {
    const d = await getJSON(`/api/v1/facilities/${encodeURIComponent(fid)}/recipe`);
    if (!d.current) {
      status.replaceChildren(el("div", { class: "error", role: "alert" }, `facility ${fid} runs no recipe yet: assign one first (canopy recipe assign)`));
      return;
    }
    base = d.current.body;
    build(base);
    status.replaceChildren(el("p", { class: "note", id: "propose-base" }, `Starting from ${d.current.recipe_id} version ${d.current.version}, which ${fid} runs now.`));
    form.hidden = false;
  } catch (err) {
    showRefusal(status, "Current recipe", err);
  }
}

main();
