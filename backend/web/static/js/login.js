// The log-in form: POST /api/v1/auth/login {name, password}; the server sets the HttpOnly
// canopy_session cookie. A refusal shows the API's message; success goes to the page asked for.
import { el, postJSON, showError } from "./api.js";

const form = document.getElementById("login-form");
const status = document.getElementById("login-status");

form.addEventListener("submit", async (event) => {
  event.preventDefault();
  const name = form.elements.name.value.trim();
  const password = form.elements.password.value;
  if (!name || !password) {
    status.replaceChildren(el("div", { class: "error", role: "alert" }, !name ? "name: enter your log-in name" : "password: enter your password"));
    (!name ? form.elements.name : form.elements.password).focus();
    return;
  }
  const button = form.querySelector("button[type=submit]");
  button.disabled = true;
  status.replaceChildren(el("span", { class: "note" }, "Logging in…"));
  try {
    await postJSON("/api/v1/auth/login", { name, password });
    const next = form.dataset.next || "/";
    window.location.assign(next.startsWith("/") && !next.startsWith("//") ? next : "/");
  } catch (err) {
    showError(status, "Log-in", err);
    form.elements.password.select();
  } finally {
    button.disabled = false;
  }
});
