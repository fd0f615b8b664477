// The jobs pages: the list with live state and stage progress, and a job's page (live progress,
// the error reason, the report, downloads, sending it to the printer queue, and the preview).

import { describeError, download, getJson, postJson } from "./api.js";
import { clear, errorBox, h, notify, progressBar } from "./dom.js";
import { bytes, dateTime } from "./format.js";
import { reportSection } from "./job-report.js";
import { followEvents } from "./sse.js";

export const JOB_PAGE_MARK = "pentaslice:job-page-open";
const FINISHED = new Set(["succeeded", "failed", "canceled"]);
const LIVE_STREAMS = 3; // the browser allows 6 connections per host; leave room for the page's calls
const LIST_POLL_MS = 4000;
// The jobs that make G-code: the upload page's orientation previews (mode orient) stay off the list.
const LISTED = "/v1/jobs?mode=planar&mode=five-axis";
const DOWNLOADS = [
  ["gcode", "G-code"],
  ["report.json", "Report (JSON)"],
  ["layers", "Layers"],
];

function statusBadge(status) {
  return h("span", { class: `badge status-${status}` }, status);
}

function parseEvent(event) {
  try {
    return JSON.parse(event.data);
  } catch {
    return null;
  }
}

// -- list ----------------------------------------------------------------------------------------

export async function mountJobList(main, _params, { signal }) {
  main.append(h("h1", {}, "Jobs"), h("p", {}, h("a", { href: "#/upload" }, "Upload a model")));
  const body = h("tbody");
  const table = h(
    "table",
    { id: "jobs-table", class: "jobs" },
    h("caption", {}, "Your jobs, newest first"),
    h("thead", {}, h("tr", {}, ["File", "Mode", "Printer", "Status", "Stage", "Progress", "Created"].map((t) => h("th", { scope: "col" }, t)))),
    body,
  );
  const empty = h("p", { hidden: true }, "No jobs yet. ", h("a", { href: "#/upload" }, "Upload a model"), " to start one.");
  const more = h("button", { type: "button", hidden: true }, "Show older jobs");
  main.append(table, empty, more);

  const rows = new Map(); // id -> {row, update(job)}
  const streams = new Map(); // id -> stream
  let cursor = null;

  function rowFor(job) {
    const status = h("td", {});
    const stage = h("td", {});
    const bar = progressBar(`Progress of ${job.source_name}`, job.progress);
    const row = h(
      "tr",
      { dataset: { job: job.id } },
      h("td", {}, h("a", { href: `#/jobs/${job.id}` }, job.source_name)),
      h("td", {}, job.mode),
      h("td", {}, job.printer),
      status,
      stage,
      h("td", {}, bar),
      h("td", {}, dateTime(job.created_at)),
    );
    const update = (state) => {
      status.replaceChildren(statusBadge(state.status));
      stage.textContent = state.stage || "–";
      bar.update(state.progress);
    };
    update(job);
    return { row, update, job };
  }

  function follow(job) {
    if (streams.has(job.id) || streams.size >= LIVE_STREAMS || FINISHED.has(job.status)) return;
    const entry = rows.get(job.id);
    const state = { ...job };
    const stream = followEvents(job.links.events, {
      onEvent: (event) => {
        const data = parseEvent(event);
        if (!data) return;
        Object.assign(state, { status: data.status, stage: data.stage ?? state.stage, progress: data.progress ?? state.progress });
        if (data.type === "status" && data.status === "succeeded") state.progress = 1;
        entry.update(state);
        if (FINISHED.has(data.status)) {
          stream.close();
          streams.delete(job.id);
          refresh();
        }
      },
      shouldReconnect: () => !FINISHED.has(state.status),
    });
    streams.set(job.id, stream);
  }

  function show(jobs, append) {
    for (const job of jobs) {
      const known = rows.get(job.id);
      if (known) {
        known.update(job);
        known.job = job;
      } else {
        const entry = rowFor(job);
        rows.set(job.id, entry);
        if (append) body.append(entry.row);
        else body.prepend(entry.row);
      }
    }
    empty.hidden = rows.size > 0;
    for (const job of jobs) follow(job);
  }

  async function refresh() {
    try {
      const page = await getJson(`${LISTED}&limit=50`, { signal });
      show([...page.items].reverse(), false);
      if (cursor === null) {
        cursor = page.next_cursor;
        more.hidden = !cursor;
      }
    } catch (error) {
      if (error.name !== "AbortError") notify(error, { kind: "error" });
    }
  }

  more.addEventListener("click", async () => {
    const page = await getJson(`${LISTED}&limit=50&cursor=${encodeURIComponent(cursor)}`, { signal });
    show(page.items, true);
    cursor = page.next_cursor;
    more.hidden = !cursor;
  });

  const first = await getJson(`${LISTED}&limit=50`, { signal });
  show(first.items, true);
  cursor = first.next_cursor;
  more.hidden = !cursor;
  // Jobs beyond the live streams (and new ones from other tabs) come in by polling, while any runs.
  const timer = setInterval(() => {
    const running = [...rows.values()].some((r) => !FINISHED.has(r.job.status) && !streams.has(r.job.id));
    if (running) refresh();
  }, LIST_POLL_MS);
  return () => {
    clearInterval(timer);
    for (const stream of streams.values()) stream.close();
  };
}

// -- one job -------------------------------------------------------------------------------------

export async function mountJobDetail(main, [jobId], { signal }) {
  performance.clearMarks(JOB_PAGE_MARK);
  performance.mark(JOB_PAGE_MARK);
  let job = await getJson(`/v1/jobs/${jobId}`, { signal });
  const title = h("h1", { id: "job-title" }, job.source_name);
  const meta = h("p", { class: "meta" });
  const badge = h("span", { id: "job-status" });
  const stageText = h("span", { id: "job-stage" });
  const bar = progressBar("Job progress", job.progress);
  const stages = h("ol", { class: "stages", id: "job-stages", "aria-label": "Stages" });
  const actions = h("div", { class: "actions" });
  const problem = h("div", { id: "job-error" });
  const finished = h("div", { id: "job-finished" });
  main.append(
    h("p", {}, h("a", { href: "#/jobs" }, "All jobs")),
    title,
    meta,
    h("section", { class: "job-state", "aria-labelledby": "state-title" },
      h("h2", { id: "state-title" }, "Status"),
      h("p", { class: "state-line", "aria-live": "polite" }, badge, " ", stageText, " ", bar),
      stages,
      actions),
    problem,
    finished,
  );

  const seenStages = [];
  let previewCleanup = null;
  let renderedFinish = false;

  function renderState() {
    meta.textContent = `${job.mode} on ${job.printer} · ${bytes(job.source_bytes)} uploaded ${dateTime(job.created_at)}`;
    badge.replaceChildren(statusBadge(job.status));
    stageText.textContent = job.stage ? `stage ${job.stage}` : "";
    bar.update(job.status === "succeeded" ? 1 : job.progress);
    // The stages come from the event stream, which replays them in order from the start.
    stages.replaceChildren(
      ...seenStages.map((name) => {
        const current = name === job.stage && !FINISHED.has(job.status);
        const failed = name === job.stage && job.status === "failed";
        const state = failed ? "failed" : current ? "running" : "done";
        return h("li", { class: `stage stage-${state}`, "aria-current": current ? "step" : null }, `${name}: ${state}`);
      }),
    );
    renderActions();
    clear(problem);
    if (job.status === "failed" && job.error) {
      const where = job.error.stage ? ` in stage ${job.error.stage}` : "";
      problem.append(
        h("div", { class: "problem", role: "alert", id: "job-error-box" },
          h("p", { class: "problem-title" }, `The job failed${where} (${job.error.kind} error)`),
          h("p", { class: "problem-detail" }, job.error.reason)),
      );
    } else if (job.status === "canceled") {
      problem.append(h("p", { class: "notice" }, "The job was canceled."));
    }
  }

  function button(label, onClick, props = {}) {
    return h("button", { type: "button", ...props, on: { click: onClick } }, label);
  }

  async function act(path, doneMessage) {
    try {
      job = await postJson(path, undefined, { signal });
      notify(doneMessage, { kind: "success" });
      renderState();
      if (!FINISHED.has(job.status)) startStream();
    } catch (error) {
      if (error.name !== "AbortError") notify(error, { kind: "error" });
    }
  }

  function renderActions() {
    clear(actions);
    if (!FINISHED.has(job.status)) actions.append(button("Cancel job", () => act(job.links.cancel, "Cancel requested.")));
    if (job.status === "failed" || job.status === "canceled") actions.append(button("Retry job", () => act(job.links.retry, "The job was queued again.")));
  }

  function renderFinished() {
    if (renderedFinish || job.status !== "succeeded") return;
    renderedFinish = true;
    if (job.report) finished.append(reportSection(job.report));
    const links = DOWNLOADS.filter(([name]) => job.artifacts[name]).map(([name, label]) =>
      button(`Download ${label}`, async (event) => {
        const target = event.currentTarget;
        target.disabled = true;
        try {
          const got = await download(job.artifacts[name], `${job.source_name}.${name}`, { signal });
          notify(`Downloaded ${got.name} (${bytes(got.bytes)}).`, { kind: "success" });
        } catch (error) {
          if (error.name !== "AbortError") notify(error, { kind: "error" });
        } finally {
          target.disabled = false;
        }
      }, { dataset: { artifact: name } }),
    );
    const queued = h("p", { id: "queue-result", "aria-live": "polite" });
    const send = button("Send to the printer queue", async () => {
      send.disabled = true;
      try {
        const print = await postJson("/v1/prints", { job_id: job.id }, { signal });
        queued.replaceChildren(`Queued as print ${print.id.slice(0, 8)} (${print.state}). `, h("a", { href: "#/farm" }, "See the farm"));
      } catch (error) {
        if (error.name !== "AbortError") queued.replaceChildren(errorBox(error));
      } finally {
        send.disabled = false;
      }
    }, { id: "send-to-queue" });
    finished.append(
      h("section", { class: "downloads", "aria-labelledby": "downloads-title" }, h("h2", { id: "downloads-title" }, "Downloads"), h("div", { class: "actions" }, links)),
      // an orient job (the upload page's orientation preview) has no G-code to print
      job.artifacts.gcode
        ? h("section", { class: "queue", "aria-labelledby": "queue-title" }, h("h2", { id: "queue-title" }, "Print"), h("div", { class: "actions" }, send), queued)
        : null,
    );
    if (job.artifacts.gcode) {
      const section = h("section", { class: "preview", id: "preview", "aria-labelledby": "preview-title" }, h("h2", { id: "preview-title" }, "Preview"));
      finished.append(section);
      import("./preview-panel.js")
        .then((panel) => panel.mountPreview(section, job, { signal }))
        .then((cleanup) => {
          previewCleanup = cleanup;
          if (signal.aborted) cleanup();
        })
        .catch((error) => {
          if (error.name !== "AbortError" && !signal.aborted) section.append(errorBox(error, { heading: "The preview could not be shown" }));
        });
    }
  }

  let stream = null;
  let lastEventId = null;
  function startStream() {
    if (stream) stream.close();
    // After a retry, follow on from the last event seen: a replay from the start would end at the old failure.
    stream = followEvents(job.links.events, {
      lastEventId,
      onEvent: async (event) => {
        if (event.id) lastEventId = event.id;
        const data = parseEvent(event);
        if (!data) return;
        if (data.stage && !seenStages.includes(data.stage)) seenStages.push(data.stage);
        job = { ...job, status: data.status, stage: data.stage ?? job.stage, progress: data.progress ?? job.progress };
        renderState();
        if (data.type === "status" && FINISHED.has(data.status)) {
          // The record has what the events do not carry: the report, the artifacts, the error.
          try {
            job = await getJson(`/v1/jobs/${jobId}`, { signal });
            renderState();
            renderFinished();
          } catch (error) {
            if (error.name !== "AbortError") notify(error, { kind: "error" });
          }
        }
      },
      onState: (state, error) => {
        if (state === "failed") notify(`Live progress stopped: ${describeError(error)}`, { kind: "error" });
      },
      shouldReconnect: () => !FINISHED.has(job.status),
    });
  }

  renderState();
  renderFinished();
  if (!FINISHED.has(job.status)) startStream();
  else startStreamForStages();

  function startStreamForStages() {
    // A finished job's stream replays its stages once and ends: the list of stages it went through.
    const replay = followEvents(job.links.events, {
      onEvent: (event) => {
        if (event.id) lastEventId = event.id;
        const data = parseEvent(event);
        if (data && data.stage && !seenStages.includes(data.stage)) {
          seenStages.push(data.stage);
          renderState();
        }
      },
      shouldReconnect: () => false,
    });
    stream = replay;
  }

  return () => {
    if (stream) stream.close();
    if (previewCleanup) previewCleanup();
  };
}
