// The single page: a hash router (#/upload, #/jobs, #/jobs/ID, #/farm), the sign-in form, and the
// hand-over between pages (each page gets an AbortSignal that ends its streams and downloads).

import { authEvents, clearToken, describeError, getJson, getToken, setToken } from "./api.js";
import { clear, h } from "./dom.js";

const main = document.getElementById("main");
const session = document.getElementById("session");

const ROUTES = [
  { pattern: /^#\/upload$/, nav: "upload", load: () => import("./upload.js"), mount: (m) => m.mountUpload },
  { pattern: /^#\/jobs$/, nav: "jobs", load: () => import("./jobs.js"), mount: (m) => m.mountJobList },
  {
    pattern: /^#\/jobs\/([0-9a-f]{8,64})$/,
    nav: "jobs",
    load: () => import("./jobs.js"),
    mount: (m) => m.mountJobDetail,
  },
  { pattern: /^#\/farm$/, nav: "farm", load: () => import("./farm.js"), mount: (m) => m.mountFarm },
];

let current = null; // {controller, cleanup}
let generation = 0;

function markNav(name) {
  for (const link of document.querySelectorAll("nav a[data-route]")) {
    if (link.dataset.route === name) link.setAttribute("aria-current", "page");
    else link.removeAttribute("aria-current");
  }
}

function leavePage() {
  if (!current) return;
  current.controller.abort();
  if (typeof current.cleanup === "function") current.cleanup();
  current = null;
}

function focusHeading() {
  const heading = main.querySelector("h1, h2");
  if (heading) {
    heading.tabIndex = -1;
    heading.focus({ preventScroll: false });
  }
}

async function route() {
  const mine = ++generation;
  leavePage();
  clear(main);
  if (!getToken()) {
    session.hidden = true;
    markNav(null);
    showSignIn();
    return;
  }
  session.hidden = false;
  const hash = location.hash || "#/upload";
  const found = ROUTES.map((r) => ({ r, m: r.pattern.exec(hash) })).find((x) => x.m);
  if (!found) {
    main.append(h("h1", {}, "Page not found"), h("p", {}, "There is no page ", h("code", {}, hash), ". "));
    main.append(h("p", {}, h("a", { href: "#/upload" }, "Upload a model"), " or ", h("a", { href: "#/jobs" }, "see your jobs"), "."));
    markNav(null);
    return;
  }
  markNav(found.r.nav);
  const controller = new AbortController();
  current = { controller, cleanup: null };
  try {
    const module = await found.r.load();
    if (mine !== generation) return;
    const cleanup = await found.r.mount(module)(main, found.m.slice(1), { signal: controller.signal });
    if (mine !== generation) {
      if (typeof cleanup === "function") cleanup();
      return;
    }
    current.cleanup = cleanup;
    focusHeading();
  } catch (error) {
    if (error.name === "AbortError" || mine !== generation) return;
    clear(main);
    main.append(h("h1", {}, "This page could not be shown"), h("p", { role: "alert", class: "problem" }, describeError(error)));
  }
}

function showSignIn(message) {
  const input = h("input", {
    id: "token-input",
    type: "password",
    name: "token",
    autocomplete: "off",
    required: true,
    spellcheck: "false",
    "aria-describedby": "token-help token-error",
  });
  const problem = h("p", { id: "token-error", class: "field-error", role: "alert" }, message || "");
  const button = h("button", { type: "submit", class: "primary" }, "Sign in");
  const form = h(
    "form",
    { class: "sign-in", "aria-labelledby": "sign-in-title" },
    h("h1", { id: "sign-in-title" }, "Sign in"),
    h(
      "p",
      { id: "token-help" },
      "Paste an API token: the admin token that ",
      h("code", {}, "pentaslice up"),
      " printed (also in ",
      h("code", {}, "DATA_DIR/admin_token"),
      ") or a token an admin made with ",
      h("code", {}, "POST /v1/tokens"),
      ". It is kept in this browser tab only, until you sign out or close the tab.",
    ),
    h("label", { for: "token-input" }, "API token"),
    input,
    problem,
    button,
  );
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const token = input.value.trim();
    if (!token) {
      problem.textContent = "Enter a token.";
      input.focus();
      return;
    }
    button.disabled = true;
    problem.textContent = "";
    try {
      // Any authenticated call tells whether the token is good; the profiles are small.
      await getJson("/v1/profiles", { headers: { Authorization: `Bearer ${token}` } });
      setToken(token);
      route();
    } catch (error) {
      problem.textContent =
        error.status === 401 ? "The API does not know this token (or it was revoked)." : describeError(error);
      button.disabled = false;
      input.focus();
    }
  });
  main.append(form);
  input.focus();
}

authEvents.addEventListener("unauthorized", (event) => {
  if (!getToken()) return;
  clearToken();
  generation++;
  leavePage();
  clear(main);
  session.hidden = true;
  showSignIn(`The API refused the token (${describeError(event.detail)}). Sign in again.`);
});

document.getElementById("sign-out").addEventListener("click", () => {
  clearToken();
  route();
});

window.addEventListener("hashchange", route);
route();
