// Server-sent events over fetch(): EventSource cannot send an Authorization header, and a token in
// the URL would end up in access logs and the browser history. The parser follows the WHATWG
// event-stream rules; the stream reconnects with Last-Event-ID, so the server replays what was missed.

import { ApiError, request } from "./api.js";

/** Incremental text/event-stream parser: feed() text as it arrives, get the complete events back. */
export class SseParser {
  constructor() {
    this.buffer = "";
    this.data = [];
    this.event = "";
    this.id = null;
    this.retryMs = null;
  }

  feed(text) {
    this.buffer += text;
    const events = [];
    let start = 0;
    for (;;) {
      const match = /\r\n|\r|\n/g;
      match.lastIndex = start;
      const found = match.exec(this.buffer);
      // A lone \r at the end may be the first half of \r\n: wait for more.
      if (!found || (found[0] === "\r" && found.index === this.buffer.length - 1)) break;
      const line = this.buffer.slice(start, found.index);
      start = found.index + found[0].length;
      const event = this.line(line);
      if (event) events.push(event);
    }
    this.buffer = this.buffer.slice(start);
    return events;
  }

  line(line) {
    if (line === "") {
      if (this.data.length === 0) {
        this.event = "";
        return null;
      }
      const event = { type: this.event || "message", data: this.data.join("\n"), id: this.id };
      this.data = [];
      this.event = "";
      return event;
    }
    if (line.startsWith(":")) return null;
    const colon = line.indexOf(":");
    const field = colon < 0 ? line : line.slice(0, colon);
    let value = colon < 0 ? "" : line.slice(colon + 1);
    if (value.startsWith(" ")) value = value.slice(1);
    if (field === "data") this.data.push(value);
    else if (field === "event") this.event = value;
    else if (field === "id" && !value.includes("\0")) this.id = value;
    else if (field === "retry" && /^\d+$/.test(value)) this.retryMs = Number(value);
    return null;
  }
}

const MAX_BACKOFF_MS = 15_000;

/**
 * Follow the event stream at `path` until close(): `onEvent({type, data, id})` for each event,
 * `onState(state, error)` with "open", "reconnecting" (network trouble; it retries) or "failed"
 * (the API refused: 401, 404...; it stops). `shouldReconnect()` decides whether a stream the server
 * ended is opened again (a job's stream ends after its last status).
 */
export function followEvents(path, { onEvent, onState = () => {}, shouldReconnect = () => true, lastEventId = null }) {
  const controller = new AbortController();
  let lastId = lastEventId;
  let closed = false;

  const pause = (ms) =>
    new Promise((resolve) => {
      const timer = setTimeout(resolve, ms);
      controller.signal.addEventListener("abort", () => clearTimeout(timer), { once: true });
    });

  async function readOnce(parser) {
    const headers = { Accept: "text/event-stream" };
    if (lastId) headers["Last-Event-ID"] = lastId;
    const response = await request(path, { headers, signal: controller.signal });
    onState("open");
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    try {
      for (;;) {
        const { value, done } = await reader.read();
        if (done) return;
        for (const event of parser.feed(value)) {
          if (event.id) lastId = event.id;
          onEvent(event);
        }
      }
    } finally {
      reader.releaseLock();
    }
  }

  (async () => {
    let backoff = 1000;
    while (!closed) {
      const parser = new SseParser();
      let wait;
      try {
        await readOnce(parser);
        backoff = 1000;
        if (closed || !shouldReconnect()) return;
        wait = parser.retryMs ?? backoff;
      } catch (error) {
        if (closed || error.name === "AbortError") return;
        if (error instanceof ApiError && error.status >= 400 && error.status < 500) {
          onState("failed", error);
          return;
        }
        onState("reconnecting", error);
        wait = Math.max(parser.retryMs ?? 0, backoff);
        backoff = Math.min(backoff * 2, MAX_BACKOFF_MS);
      }
      await pause(wait);
    }
  })();

  return {
    close() {
      closed = true;
      controller.abort();
    },
  };
}
