// The orientation an automatic preset would choose, before slicing: an orient job (the server's own
// ingest and orient stages, nothing sliced) on the same file, printer and settings, followed over its
// event stream; what comes back is its report (the turn and the scores) and its placed model.

import { ApiError, getJson, request, uploadForm } from "./api.js";
import { followEvents } from "./sse.js";
import { parseStl } from "./stl.js";

const FINISHED = new Set(["succeeded", "failed", "canceled"]);
const STL_HEADER_BYTES = 84;
const STL_TRIANGLE_BYTES = 50;

/** The orient job ended without success: `job` is its record (status, and the error when it failed). */
export class OrientJobError extends Error {
  constructor(job) {
    const error = job.error;
    super(error ? error.reason : `the orientation preview was ${job.status}`);
    this.name = "OrientJobError";
    this.job = job;
  }
}

function parsed(event) {
  try {
    return JSON.parse(event.data);
  } catch {
    return null;
  }
}

/** Resolves once the job's stream reports a final status; `onEvent(data)` sees every event on the way. */
function untilFinished(job, signal, onEvent) {
  return new Promise((resolve, reject) => {
    let status = job.status;
    const stream = followEvents(job.links.events, {
      onEvent: (event) => {
        const data = parsed(event);
        if (!data) return;
        status = data.status;
        onEvent(data);
        if (data.type === "status" && FINISHED.has(data.status)) {
          stream.close();
          resolve();
        }
      },
      onState: (state, error) => {
        if (state === "failed") {
          stream.close();
          reject(error);
        }
      },
      shouldReconnect: () => !FINISHED.has(status),
    });
    signal.addEventListener(
      "abort",
      () => {
        stream.close();
        reject(new DOMException("preview abandoned", "AbortError"));
      },
      { once: true },
    );
  });
}

/**
 * Run an orient job on `file` with `printer` and the flat `settings` overrides. Resolves to {job,
 * report, model}: model is parseStl() of its model.stl, or null when that holds more than
 * `maxBytes`. Rejects with ApiError when the API refuses the upload, OrientJobError when the job fails.
 */
export async function previewOrientation({ file, printer, settings, signal, maxBytes, onUpload, onEvent }) {
  const body = new FormData();
  body.append("printer", printer);
  body.append("mode", "orient");
  body.append("settings", JSON.stringify(settings));
  body.append("file", file, file.name);
  const created = await uploadForm("/v1/jobs", body, { signal, onProgress: onUpload });
  await untilFinished(created, signal, onEvent || (() => {}));
  // The record has what the events do not carry: the report, the artifacts, the error.
  const job = await getJson(`/v1/jobs/${created.id}`, { signal });
  if (job.status !== "succeeded") throw new OrientJobError(job);
  const link = job.artifacts["model.stl"];
  if (!job.report || !link) {
    throw new ApiError({ status: 0, title: "The orientation preview is incomplete", detail: "the job has no report or model.stl" });
  }
  const triangles = (job.report.parts || []).reduce((sum, part) => sum + (part.triangles || 0), 0);
  let model = null;
  if (STL_HEADER_BYTES + STL_TRIANGLE_BYTES * triangles <= maxBytes) {
    const response = await request(link, { signal });
    model = parseStl(await response.arrayBuffer());
  }
  return { job, report: job.report, model };
}
