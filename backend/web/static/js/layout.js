// The account area of every page: the user's name and a log-out button when a session cookie
// was sent and the server has the users part (data-auth-me="1"), else the log-in link.
import { el, getJSON, postJSON, showError } from "./api.js";

async function account() {
  const box = document.getElementById("account");
  if (!box || box.dataset.authMe !== "1") return;
  let me;
  try {
    me = await getJSON("/api/v1/auth/me");
  } catch (err) {
    if (err.status === 401) {
      box.replaceChildren(el("a", { href: box.dataset.loginHref }, "Log in"));
    } else {
      showError(box, "Who am I", err);
    }
    return;
  }
  const out = el("button", { type: "button", id: "logout" }, "Log out");
  out.addEventListener("click", async () => {
    try {
      await postJSON("/api/v1/auth/logout", {});
      window.location.assign("/login");
    } catch (err) {
      showError(box, "Log-out", err);
    }
  });
  box.replaceChildren(el("span", { class: "user", id: "user-name" }, me.user), out);
}

account();
