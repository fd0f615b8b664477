// The one way the pages talk to the API: the bearer token from sessionStorage on every call, and
// every refusal turned into an ApiError that carries the RFC 9457 problem (title, detail, fields).

const TOKEN_KEY = "pentaslice.token";
const PROBLEM_PREFIX = "urn:pentaslice:problem:";

/** Fired with {detail: ApiError} when the API refuses the token (401): the app asks for a new one. */
export const authEvents = new EventTarget();

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(token) {
  sessionStorage.setItem(TOKEN_KEY, token);
}

export function clearToken() {
  sessionStorage.removeItem(TOKEN_KEY);
}

/** A refused or failed call: `status` 0 means the API did not answer at all. */
export class ApiError extends Error {
  constructor({ status, title, detail = "", type = "about:blank", errors = [], instance = null }) {
    super(detail ? `${title}: ${detail}` : title);
    this.name = "ApiError";
    this.status = status;
    this.title = title;
    this.detail = detail;
    this.type = type;
    this.errors = Array.isArray(errors) ? errors : [];
    this.instance = instance;
  }

  /** The problem's stable kind (`unknown-format`, `job-not-found`...), or null. */
  get kind() {
    return this.type.startsWith(PROBLEM_PREFIX) ? this.type.slice(PROBLEM_PREFIX.length) : null;
  }
}

/** One line a person can act on: "Unsupported Media Type: cube.txt is not a mesh...". */
export function describeError(error) {
  if (error instanceof ApiError) {
    const fields = error.errors
      .filter((e) => e.message && !error.detail.includes(e.message))
      .map((e) => `${e.field}: ${e.message}`);
    return [error.message, ...fields].join("; ");
  }
  return error && error.message ? error.message : String(error);
}

async function problemFrom(response) {
  const status = response.status;
  const type = response.headers.get("content-type") || "";
  let body = null;
  let text = "";
  try {
    if (type.includes("json")) body = await response.json();
    else text = (await response.text()).trim().slice(0, 300);
  } catch {
    // A body that does not parse still leaves the status to report.
  }
  if (body && typeof body === "object" && !Array.isArray(body)) {
    return new ApiError({
      status,
      title: body.title || response.statusText || `HTTP ${status}`,
      detail: body.detail || (Array.isArray(body.detail) ? JSON.stringify(body.detail) : ""),
      type: body.type || "about:blank",
      errors: body.errors || [],
      instance: body.instance || null,
    });
  }
  return new ApiError({ status, title: response.statusText || `HTTP ${status}`, detail: text });
}

function networkError(cause) {
  return new ApiError({
    status: 0,
    title: "The API did not answer",
    detail: `${cause && cause.message ? cause.message : cause}; check that the server at ${location.origin} is running`,
  });
}

function authHeaders(headers) {
  const out = new Headers(headers || {});
  const token = getToken();
  if (token && !out.has("Authorization")) out.set("Authorization", `Bearer ${token}`);
  return out;
}

function refused(error) {
  if (error.status === 401) authEvents.dispatchEvent(new CustomEvent("unauthorized", { detail: error }));
  return error;
}

/**
 * fetch() with the token; resolves to the Response when it is 2xx/3xx, else rejects with ApiError.
 * `range: [start, end)` asks for those bytes only; `json` is sent as the JSON body.
 */
export async function request(path, { method = "GET", json, body, headers, signal, range } = {}) {
  const sent = authHeaders(headers);
  if (json !== undefined) {
    sent.set("Content-Type", "application/json");
    body = JSON.stringify(json);
  }
  if (range) sent.set("Range", `bytes=${range[0]}-${range[1] - 1}`);
  let response;
  try {
    response = await fetch(path, { method, headers: sent, body, signal, cache: "no-store" });
  } catch (error) {
    if (error.name === "AbortError") throw error;
    throw networkError(error);
  }
  if (!response.ok) throw refused(await problemFrom(response));
  return response;
}

export async function getJson(path, options = {}) {
  const response = await request(path, options);
  return response.status === 204 ? null : response.json();
}

export async function postJson(path, json, options = {}) {
  const response = await request(path, { ...options, method: "POST", json });
  return response.status === 204 ? null : response.json();
}

/**
 * POST a multipart form with upload progress (fetch cannot report it); resolves to the JSON answer.
 * `onProgress(sentBytes, totalBytes)` is called while the body goes out.
 */
export function uploadForm(path, form, { onProgress, signal } = {}) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    const token = getToken();
    if (token) xhr.setRequestHeader("Authorization", `Bearer ${token}`);
    xhr.responseType = "text";
    if (onProgress) xhr.upload.addEventListener("progress", (e) => onProgress(e.loaded, e.total));
    xhr.addEventListener("load", async () => {
      const headers = new Headers();
      const type = xhr.getResponseHeader("content-type");
      if (type) headers.set("content-type", type);
      const response = new Response(xhr.status === 204 ? null : xhr.responseText, {
        status: xhr.status,
        statusText: xhr.statusText,
        headers,
      });
      if (response.ok) resolve(await response.json());
      else reject(refused(await problemFrom(response)));
    });
    xhr.addEventListener("error", () => reject(networkError(new Error("the upload was cut off"))));
    xhr.addEventListener("abort", () => reject(new DOMException("upload aborted", "AbortError")));
    if (signal) signal.addEventListener("abort", () => xhr.abort(), { once: true });
    xhr.send(form);
  });
}

function filenameFrom(disposition, fallback) {
  if (!disposition) return fallback;
  const star = /filename\*=UTF-8''([^;]+)/i.exec(disposition);
  if (star) return decodeURIComponent(star[1]);
  const plain = /filename="([^"]+)"/i.exec(disposition);
  return plain ? plain[1] : fallback;
}

/** Download an artifact with the token (a plain link could not send it) and hand it to the browser. */
export async function download(path, fallbackName, { signal } = {}) {
  const response = await request(path, { signal });
  const name = filenameFrom(response.headers.get("content-disposition"), fallbackName);
  const blob = await response.blob();
  const url = URL.createObjectURL(blob);
  const link = document.createElement("a");
  link.href = url;
  link.download = name;
  link.hidden = true;
  document.body.append(link);
  link.click();
  link.remove();
  // The browser has taken the blob once the click's task is over.
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
  return { name, bytes: blob.size };
}
