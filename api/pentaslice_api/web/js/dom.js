// Small DOM helpers: build elements declaratively and show messages in the page's alert region.

import { ApiError, describeError } from "./api.js";

/**
 * h("button", {type: "button", class: "primary", on: {click}}, "Slice") -> <button>.
 * Props: class, text, dataset, on (event -> handler), hidden, and any attribute or property.
 */
export function h(tag, props = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(props || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") el.className = value;
    else if (key === "text") el.textContent = value;
    else if (key === "dataset") Object.assign(el.dataset, value);
    else if (key === "on") for (const [type, fn] of Object.entries(value)) el.addEventListener(type, fn);
    else if (key === "for") el.htmlFor = value;
    else if (key in el && typeof value !== "string") el[key] = value;
    else el.setAttribute(key, value === true ? "" : String(value));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const child of children.flat(Infinity)) {
    if (child === null || child === undefined || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
}

export function clear(el) {
  el.replaceChildren();
  return el;
}

/** A problem box for an error: the API's title and detail, and each invalid field on its own line. */
export function errorBox(error, { heading } = {}) {
  const box = h("div", { class: "problem", role: "alert", tabindex: "-1" });
  if (error instanceof ApiError) {
    box.append(h("p", { class: "problem-title" }, heading || error.title));
    if (error.detail) box.append(h("p", { class: "problem-detail" }, error.detail));
    const fields = error.errors.filter((e) => e.message && e.message !== error.detail);
    if (fields.length) {
      box.append(h("ul", {}, fields.map((e) => h("li", {}, h("code", {}, e.field), ": ", e.message))));
    }
    if (error.status) box.append(h("p", { class: "problem-status" }, `HTTP ${error.status}`));
  } else {
    box.append(h("p", { class: "problem-title" }, heading || "Something went wrong"));
    box.append(h("p", { class: "problem-detail" }, describeError(error)));
  }
  return box;
}

/** Show a message in the page's alert region; errors stay until dismissed, others fade after a while. */
export function notify(message, { kind = "info", timeoutMs = 6000 } = {}) {
  const region = document.getElementById("alerts");
  const text = message instanceof Error ? describeError(message) : message;
  const note = h("div", { class: `alert alert-${kind}`, role: kind === "error" ? "alert" : "status" });
  const dismiss = h("button", { type: "button", class: "link", on: { click: () => note.remove() } }, "Dismiss");
  note.append(h("span", {}, text), dismiss);
  region.append(note);
  if (kind !== "error") setTimeout(() => note.remove(), timeoutMs);
  return note;
}

/** A labelled <progress> with a percentage next to it (value 0..1, or null for "unknown"). */
export function progressBar(label, value, { showText = true } = {}) {
  const bar = h("progress", { max: 1, "aria-label": label });
  const text = h("span", { class: "progress-text", hidden: !showText });
  const wrap = h("span", { class: "progress" }, bar, text);
  wrap.update = (v) => {
    if (v === null || v === undefined) {
      bar.removeAttribute("value");
      text.textContent = "";
    } else {
      bar.value = v;
      text.textContent = `${Math.round(v * 100)} %`;
    }
  };
  wrap.update(value);
  return wrap;
}
