// Server-Sent Events over fetch.
//
// The browser's EventSource cannot send the X-API-Key header, so this reads
// the text/event-stream body itself. It reconnects with backoff (sending
// Last-Event-ID) and reports the connection state, so the page can tell an
// operator that the live view is stale rather than silently freezing.

import { apiUrl, authHeaders, errorFromResponse, networkError } from "./api.js";

function parseBlock(block) {
  const msg = { event: "message", data: "", id: null };
  const data = [];
  for (const line of block.split("\n")) {
    if (!line || line.startsWith(":")) continue;
    const i = line.indexOf(":");
    const field = i < 0 ? line : line.slice(0, i);
    const value = i < 0 ? "" : line.slice(i + 1).replace(/^ /, "");
    if (field === "event") msg.event = value;
    else if (field === "data") data.push(value);
    else if (field === "id") msg.id = value;
  }
  msg.data = data.join("\n");
  return data.length ? msg : null;
}

/**
 * Follow an event stream until stop() or until onMessage returns true
 * ("done": e.g. the job reached a terminal state).
 *   onMessage({event, data, id}) -> boolean|void
 *   onStatus("open" | "retrying" | "closed", detail)
 */
export function followEvents(path, { onMessage, onStatus = () => {}, maxDelay = 15000 } = {}) {
  const controller = new AbortController();
  let lastId = null;
  let stopped = false;
  let delay = 1000;

  async function once() {
    const headers = { Accept: "text/event-stream", ...authHeaders() };
    if (lastId) headers["Last-Event-ID"] = lastId;
    let resp;
    try {
      resp = await fetch(apiUrl(path), { headers, signal: controller.signal, cache: "no-store" });
    } catch (e) {
      if (e.name === "AbortError") throw e;
      throw networkError();
    }
    if (!resp.ok) {
      let body = null;
      try {
        body = await resp.json();
      } catch {
        /* not JSON */
      }
      const err = errorFromResponse(resp.status, body);
      err.fatal = resp.status >= 400 && resp.status < 500 && resp.status !== 429;
      throw err;
    }
    onStatus("open");
    delay = 1000;
    const reader = resp.body.pipeThrough(new TextDecoderStream()).getReader();
    let buf = "";
    for (;;) {
      let chunk;
      try {
        chunk = await reader.read();
      } catch (e) {
        if (e.name === "AbortError") throw e;
        throw networkError(); // the connection dropped mid-stream
      }
      const { value, done } = chunk;
      if (done) return false;
      buf += value.replace(/\r\n?/g, "\n");
      let cut;
      while ((cut = buf.indexOf("\n\n")) >= 0) {
        const msg = parseBlock(buf.slice(0, cut));
        buf = buf.slice(cut + 2);
        if (!msg) continue;
        if (msg.id) lastId = msg.id;
        if (onMessage(msg) === true) return true;
      }
    }
  }

  (async () => {
    let finalError = null;
    while (!stopped) {
      try {
        if (await once()) break;
        // The server closed the stream without a terminal event: reconnect.
        if (stopped) break;
        onStatus("retrying", { delay, error: null });
      } catch (e) {
        if (stopped || e.name === "AbortError") break;
        if (e.fatal) {
          finalError = e;
          break;
        }
        onStatus("retrying", { delay, error: e });
      }
      await new Promise((r) => setTimeout(r, delay));
      delay = Math.min(maxDelay, delay * 2);
    }
    onStatus("closed", { error: finalError });
  })();

  return {
    stop() {
      stopped = true;
      controller.abort();
    },
  };
}
