// Following a session's server-sent events with fetch, so the bearer token travels in a
// header (EventSource cannot send one, and a token in the URL would end up in logs).
//
// The stream ends after the session's terminal "state" event. If the connection drops
// before that, we reconnect after the server's `retry:` interval with Last-Event-ID,
// and skip any event whose id we have already handled: no event is lost or repeated.

import { authHeaders, ApiError } from "./api.js";

const TERMINAL = new Set(["completed", "failed", "cancelled", "interrupted"]);

// Parse text/event-stream (WHATWG HTML 9.2) from a reader; call onFrame per event.
async function readFrames(reader, onFrame, onRetry) {
  const decoder = new TextDecoder();
  let buffer = "";
  let fields = { id: null, event: "message", data: [] };
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += decoder.decode(value, { stream: true });
    let newline;
    while ((newline = buffer.search(/\r\n|\r|\n/)) >= 0) {
      const line = buffer.slice(0, newline);
      buffer = buffer.slice(newline + (buffer.startsWith("\r\n", newline) ? 2 : 1));
      if (line === "") {
        if (fields.data.length) onFrame(fields);
        fields = { id: fields.id, event: "message", data: [] };
        continue;
      }
      if (line.startsWith(":")) continue; // keep-alive comment
      const colon = line.indexOf(":");
      const name = colon < 0 ? line : line.slice(0, colon);
      let value = colon < 0 ? "" : line.slice(colon + 1);
      if (value.startsWith(" ")) value = value.slice(1);
      if (name === "id") fields.id = value;
      else if (name === "event") fields.event = value;
      else if (name === "data") fields.data.push(value);
      else if (name === "retry" && /^\d+$/.test(value)) onRetry(Number(value));
    }
  }
}

// Follow until the terminal state event or until `signal` aborts. `onEvent(type, data, id)`
// sees each event once, in id order; `onStatus(text)` hears about connections.
export async function followEvents(sessionId, { onEvent, onStatus, signal }) {
  let lastId = 0;
  let retryMs = 2000;
  let connections = 0;
  let finished = false;
  while (!finished && !signal.aborted) {
    const headers = { Accept: "text/event-stream", ...authHeaders() };
    if (lastId > 0) headers["Last-Event-ID"] = String(lastId);
    try {
      const response = await fetch(`/v1/sessions/${encodeURIComponent(sessionId)}/events`, {
        headers,
        signal,
        cache: "no-store",
      });
      if (!response.ok) {
        let problem = null;
        try {
          problem = await response.json();
        } catch {
          problem = null;
        }
        throw new ApiError(response.status, problem);
      }
      connections += 1;
      onStatus(connections === 1 ? "live" : `live (resumed after event ${lastId})`, connections);
      await readFrames(
        response.body.getReader(),
        (frame) => {
          const id = Number(frame.id);
          if (!(id > lastId)) return; // already handled before a reconnect
          lastId = id;
          const data = JSON.parse(frame.data.join("\n"));
          onEvent(frame.event, data, id);
          if (frame.event === "state" && TERMINAL.has(data.state)) finished = true;
        },
        (ms) => {
          retryMs = ms;
        },
      );
    } catch (err) {
      if (signal.aborted) return;
      if (err instanceof ApiError && err.status !== 503) throw err; // retrying will not help
    }
    if (!finished && !signal.aborted) {
      onStatus(`connection lost after event ${lastId}; reconnecting`, connections);
      await new Promise((resolve) => setTimeout(resolve, retryMs));
    }
  }
  if (finished) onStatus("ended", connections);
}
