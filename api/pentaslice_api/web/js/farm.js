// The printer farm: printers (state, temperatures, progress of the current print), the queue with
// its actions (pause, resume, cancel, requeue, emergency stop), "bed is clear", and a form to send
// a succeeded job to the queue. Live from GET /v1/farm/events: every change refreshes the lists.

import { describeError, getJson, postJson } from "./api.js";
import { clear, errorBox, h, notify, progressBar } from "./dom.js";
import { dateTime, duration, number } from "./format.js";
import { followEvents } from "./sse.js";

const REFRESH_DELAY_MS = 200;
const STATE_LABELS = {
  idle: "idle",
  printing: "printing",
  paused: "paused",
  interrupted: "interrupted",
  offline: "offline",
  needs_bed_clear: "needs bed clear",
};
const HEATERS = { T: "Nozzle", T0: "Nozzle", T1: "Nozzle 2", B: "Bed", C: "Chamber" };
const CONFIRM_MS = 5000;

function badge(state) {
  return h("span", { class: `badge state-${state}` }, STATE_LABELS[state] || state);
}

function temperatures(progress) {
  const temps = progress && progress.temperatures ? Object.entries(progress.temperatures) : [];
  if (!temps.length) return "–";
  return temps
    .map(([name, t]) => `${HEATERS[name] || name} ${number(t.actual, 1)} °C${t.target ? ` → ${number(t.target, 0)} °C` : ""}`)
    .join(", ");
}

function progressLine(progress) {
  if (!progress) return "–";
  const parts = [`${number(progress.percent, 1)} %`];
  if (progress.layers_total) parts.push(`layer ${progress.layer} of ${progress.layers_total}`);
  if (progress.lines_total) parts.push(`line ${progress.line} of ${progress.lines_total}`);
  if (Number.isFinite(progress.eta_s)) parts.push(`${duration(progress.eta_s)} left`);
  return parts.join(", ");
}

function capabilities(caps) {
  if (!caps) return "not reported yet";
  const volume = caps.build_volume_mm.map((v) => number(v, 0)).join(" × ");
  return `${caps.kinematics}, ${volume} mm, nozzle ${caps.nozzle_diameter_mm} mm${caps.material ? `, ${caps.material}` : ""}`;
}

/** A button that asks to be pressed a second time before it acts (for the emergency stop). */
function confirmingButton(label, confirmLabel, action) {
  let armed = null;
  const button = h("button", { type: "button", class: "danger" }, label);
  button.addEventListener("click", () => {
    if (!armed) {
      button.textContent = confirmLabel;
      armed = setTimeout(() => {
        armed = null;
        button.textContent = label;
      }, CONFIRM_MS);
      return;
    }
    clearTimeout(armed);
    armed = null;
    button.textContent = label;
    action();
  });
  return button;
}

export async function mountFarm(main, _params, { signal }) {
  const live = h("p", { id: "farm-live", class: "live", role: "status" }, "Connecting to live updates…");
  const printerList = h("div", { id: "printers", class: "printer-list" });
  const queueBody = h("tbody");
  const queueEmpty = h("p", { hidden: true }, "Nothing in the queue.");
  const sendSection = h("section", { class: "send", "aria-labelledby": "send-title" }, h("h2", { id: "send-title" }, "Send a job to the queue"));
  main.append(
    h("h1", {}, "Printer farm"),
    live,
    h("section", { "aria-labelledby": "printers-title" }, h("h2", { id: "printers-title" }, "Printers"), printerList),
    h(
      "section",
      { "aria-labelledby": "queue-title" },
      h("h2", { id: "queue-title" }, "Queue"),
      h(
        "table",
        { id: "queue", class: "queue" },
        h("caption", { class: "visually-hidden" }, "Prints, newest first"),
        h("thead", {}, h("tr", {}, ["Print", "State", "Printer", "Priority", "Progress", "Sent", "Actions"].map((t) => h("th", { scope: "col" }, t)))),
        queueBody,
      ),
      queueEmpty,
    ),
    sendSection,
  );

  let printers = [];
  let prints = [];

  async function act(call, message) {
    try {
      await call();
      notify(message, { kind: "success" });
      schedule();
    } catch (error) {
      if (error.name !== "AbortError") notify(error, { kind: "error" });
    }
  }

  function printerCard(p) {
    const bar = progressBar(`Progress of ${p.name}`, p.progress ? p.progress.percent / 100 : null, { showText: false });
    if (!p.progress) bar.hidden = true;
    const actions = h("div", { class: "actions" });
    if (p.state === "needs_bed_clear") {
      actions.append(
        h("button", { type: "button", on: { click: () => act(() => postJson(`/v1/printers/${p.id}/clear`, undefined, { signal }), `${p.name}: bed marked clear.`) } }, "Bed is clear"),
      );
    }
    const current = p.current_print ? prints.find((x) => x.id === p.current_print) : null;
    return h(
      "article",
      { class: "printer", dataset: { printer: p.id, state: p.state } },
      h("h3", {}, p.name, " ", badge(p.state)),
      h(
        "dl",
        {},
        h("dt", {}, "Printing"),
        h("dd", { class: "current-print" }, current ? current.name : p.current_print ? p.current_print.slice(0, 8) : "–"),
        h("dt", {}, "Progress"),
        h("dd", { class: "printer-progress" }, bar, " ", h("span", { class: "progress-line" }, progressLine(p.progress))),
        h("dt", {}, "Temperatures"),
        h("dd", { class: "temperatures" }, temperatures(p.progress)),
        h("dt", {}, "Machine"),
        h("dd", {}, capabilities(p.capabilities)),
        h("dt", {}, "Firmware"),
        h("dd", {}, p.firmware ? p.firmware.name || "–" : "–"),
        h("dt", {}, "Tags"),
        h("dd", {}, p.tags.length ? p.tags.join(", ") : "–"),
        h("dt", {}, "Last seen"),
        h("dd", {}, p.online ? `online, ${dateTime(p.last_seen_at)}` : p.last_seen_at ? dateTime(p.last_seen_at) : "never"),
      ),
      actions,
    );
  }

  function printActions(print) {
    const cell = h("div", { class: "actions" });
    const post = (action, message) => () => act(() => postJson(`/v1/prints/${print.id}/${action}`, undefined, { signal }), message);
    const named = (label) => `${label} ${print.name}`;
    if (print.state === "printing") cell.append(h("button", { type: "button", "aria-label": named("Pause"), on: { click: post("pause", "Pause sent to the printer.") } }, "Pause"));
    if (print.state === "paused") cell.append(h("button", { type: "button", "aria-label": named("Resume"), on: { click: post("resume", "Resume sent to the printer.") } }, "Resume"));
    if (print.state === "interrupted") cell.append(h("button", { type: "button", "aria-label": named("Requeue"), on: { click: post("requeue", "The print is queued again.") } }, "Requeue"));
    if (["queued", "assigned", "printing", "paused", "interrupted"].includes(print.state)) {
      cell.append(h("button", { type: "button", "aria-label": named("Cancel"), on: { click: post("cancel", "Cancel sent.") } }, "Cancel"));
    }
    if (["assigned", "printing", "paused"].includes(print.state)) {
      const stop = confirmingButton("Emergency stop", "Press again to stop now", post("emergency-stop", "Emergency stop sent."));
      stop.setAttribute("aria-label", named("Emergency stop"));
      cell.append(stop);
    }
    return cell;
  }

  function printRow(print) {
    const printer = printers.find((p) => p.id === print.printer_id);
    const bar = progressBar(`Progress of print ${print.name}`, print.progress ? print.progress.percent / 100 : null, { showText: false });
    const reason = print.reason ? h("p", { class: "hint" }, `${print.reason.kind}: ${print.reason.detail}`) : null;
    return h(
      "tr",
      { dataset: { print: print.id, state: print.state } },
      h("td", {}, h("a", { href: `#/jobs/${print.job_id}` }, print.name), reason),
      h("td", {}, badge(print.state)),
      h("td", {}, printer ? printer.name : print.requested_printer ? `only ${print.requested_printer}` : "any"),
      h("td", {}, print.priority),
      h("td", {}, print.progress ? [bar, " ", progressLine(print.progress)] : "–"),
      h("td", {}, dateTime(print.created_at)),
      h("td", {}, printActions(print)),
    );
  }

  function render() {
    const focused = document.activeElement && main.contains(document.activeElement) ? document.activeElement.getAttribute("aria-label") || document.activeElement.textContent : null;
    printerList.replaceChildren(...(printers.length ? printers.map(printerCard) : [h("p", {}, "No printers yet: an admin adds them with POST /v1/printers.")]));
    queueBody.replaceChildren(...prints.map(printRow));
    queueEmpty.hidden = prints.length > 0;
    // Keep keyboard focus on the same button across the redraw.
    if (focused) {
      const again = [...main.querySelectorAll("button")].find((b) => (b.getAttribute("aria-label") || b.textContent) === focused);
      if (again) again.focus();
    }
  }

  async function load() {
    [printers, prints] = await Promise.all([getJson("/v1/printers", { signal }), getJson("/v1/prints?limit=200", { signal })]);
    render();
  }

  let timer = null;
  let loading = null;
  let again = false;
  function schedule() {
    if (timer) return;
    timer = setTimeout(async () => {
      timer = null;
      if (loading) {
        again = true;
        return;
      }
      loading = load()
        .catch((error) => {
          if (error.name !== "AbortError") live.textContent = `Could not refresh: ${describeError(error)}`;
        })
        .finally(() => {
          loading = null;
          if (again) {
            again = false;
            schedule();
          }
        });
    }, REFRESH_DELAY_MS);
  }

  await load();
  const stream = followEvents("/v1/farm/events", {
    onEvent: () => schedule(),
    onState: (state, error) => {
      if (state === "open") {
        live.textContent = "Live: every change shows here as it happens.";
        schedule();
      } else if (state === "reconnecting") live.textContent = `Live updates interrupted (${describeError(error)}); reconnecting…`;
      else live.textContent = `Live updates stopped: ${describeError(error)}`;
    },
  });

  await buildSendForm(sendSection, { signal, printers: () => printers, onSent: schedule });
  return () => {
    stream.close();
    clearTimeout(timer);
  };
}

async function buildSendForm(section, { signal, printers, onSent }) {
  const page = await getJson("/v1/jobs?status=succeeded&mode=planar&mode=five-axis&limit=100", { signal });
  if (!page.items.length) {
    section.append(h("p", {}, "No sliced job to send yet. ", h("a", { href: "#/upload" }, "Upload a model"), " first."));
    return;
  }
  const jobSelect = h("select", { id: "send-job", name: "job" }, page.items.map((j) => h("option", { value: j.id }, `${j.source_name} (${j.printer}, ${dateTime(j.finished_at)})`)));
  const printerSelect = h("select", { id: "send-printer", name: "printer" }, h("option", { value: "" }, "Any printer that fits"), printers().map((p) => h("option", { value: p.id }, p.name)));
  const priority = h("input", { id: "send-priority", type: "number", min: "-100", max: "100", step: "1", value: "0", "aria-describedby": "send-priority-hint" });
  const material = h("input", { id: "send-material", type: "text", placeholder: "e.g. PLA", maxlength: "32" });
  const tags = h("input", { id: "send-tags", type: "text", placeholder: "e.g. enclosed, large", "aria-describedby": "send-tags-hint" });
  const result = h("div", { id: "send-result", "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "primary" }, "Send to the queue");
  const form = h(
    "form",
    { id: "send-form", novalidate: true },
    h("div", { class: "setting" }, h("label", { for: "send-job" }, "Job"), jobSelect),
    h("div", { class: "setting" }, h("label", { for: "send-printer" }, "Printer"), printerSelect),
    h("div", { class: "setting" }, h("label", { for: "send-priority" }, "Priority"), priority, h("p", { class: "hint", id: "send-priority-hint" }, "From -100 to 100; higher prints first.")),
    h("div", { class: "setting" }, h("label", { for: "send-material" }, "Material"), material),
    h("div", { class: "setting" }, h("label", { for: "send-tags" }, "Printer tags"), tags, h("p", { class: "hint", id: "send-tags-hint" }, "Comma-separated; the printer must have all of them.")),
    h("div", { class: "actions" }, submit),
    result,
  );
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clear(result);
    const level = Number(priority.value);
    if (!Number.isInteger(level) || level < -100 || level > 100) {
      result.append(h("p", { class: "problem", role: "alert" }, "Priority must be a whole number from -100 to 100."));
      priority.focus();
      return;
    }
    const body = {
      job_id: jobSelect.value,
      priority: level,
      tags: tags.value.split(",").map((t) => t.trim()).filter(Boolean),
    };
    if (printerSelect.value) body.printer_id = printerSelect.value;
    if (material.value.trim()) body.material = material.value.trim();
    submit.disabled = true;
    try {
      const print = await postJson("/v1/prints", body, { signal });
      result.append(h("p", { role: "status" }, `Sent: print ${print.id.slice(0, 8)} is ${print.state}.`));
      onSent();
    } catch (error) {
      if (error.name !== "AbortError") result.append(errorBox(error, { heading: `Not sent: ${error.title || "error"}` }));
    } finally {
      submit.disabled = false;
    }
  });
  section.append(form);
}
