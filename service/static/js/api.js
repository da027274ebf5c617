// The one place that talks HTTP to the job service.
//
// Every failure becomes an ApiError whose `message` is meant for a person
// (operators read it on screen); `fields` carries per-parameter validation
// messages so the submit form can show them next to their inputs.

const KEY_STORAGE = "selfsample.apiKey";

export class ApiError extends Error {
  constructor(message, { status = 0, fields = {}, detail = null } = {}) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.fields = fields;
    this.detail = detail;
  }
}

// Listeners told when the server refuses the key, so the shell can ask for one.
const authListeners = new Set();
export function onAuthRequired(fn) {
  authListeners.add(fn);
}

export function getApiKey() {
  return sessionStorage.getItem(KEY_STORAGE) || "";
}

export function setApiKey(key) {
  if (key) sessionStorage.setItem(KEY_STORAGE, key);
  else sessionStorage.removeItem(KEY_STORAGE);
}

export function authHeaders() {
  const key = getApiKey();
  return key ? { "X-API-Key": key } : {};
}

// Relative to the page, so the dashboard also works behind a path prefix.
export function apiUrl(path, query = {}) {
  const url = new URL(path.replace(/^\//, ""), document.baseURI);
  for (const [k, v] of Object.entries(query)) {
    if (v !== undefined && v !== null && v !== "") url.searchParams.set(k, v);
  }
  return url.toString();
}

const STATUS_MESSAGES = {
  400: "The server rejected the request",
  401: "The server needs a valid API key",
  403: "This API key may not do that",
  404: "Not found: the job may have been deleted",
  409: "Not possible in the job's current state",
  413: "The file is larger than the server accepts",
  415: "The server does not accept this kind of file",
  422: "Some values are not valid",
  429: "The server is busy; try again in a moment",
};

// Every error is a problem (RFC 9457): {type, title, status, detail, errors?}.
// `detail` is one readable line; a validation error also lists its fields:
// {errors: [{field: "points", loc: ["body", "points"], msg: "..."}]}, which
// become {points: "..."} for the form. (A list in `detail` is what servers
// before problem details sent; it is read the same way.)
function fieldsFromErrors(errors) {
  const fields = {};
  if (!Array.isArray(errors)) return fields;
  for (const item of errors) {
    if (!item || typeof item !== "object") continue;
    const loc = Array.isArray(item.loc) ? item.loc.filter((p) => !["body", "query", "path", "header"].includes(p)) : [];
    const name = item.field ? String(item.field).split(".")[0] : loc.length ? String(loc[0]) : "_form";
    const msg = String(item.msg || "invalid value").replace(/^Value error, /, "");
    fields[name] = fields[name] ? `${fields[name]}; ${msg}` : msg;
  }
  return fields;
}

function detailText(body) {
  if (!body || typeof body !== "object") return null;
  const d = body.detail ?? body.title;
  return typeof d === "string" && d ? d : null;
}

export function errorFromResponse(status, body) {
  const fields = fieldsFromErrors(body && (Array.isArray(body.errors) ? body.errors : body.detail));
  let message = detailText(body);
  if (!message && Object.keys(fields).length) {
    message = Object.entries(fields)
      .map(([k, v]) => (k === "_form" ? v : `${k}: ${v}`))
      .join("; ");
  }
  const base = STATUS_MESSAGES[status] || (status >= 500 ? `The server had a problem (HTTP ${status}); try again, and check the server's log if it keeps happening` : `Request failed (HTTP ${status})`);
  if (!message) message = base;
  else if (status === 401 || status === 403) message = `${base}: ${message}`;
  return new ApiError(message, { status, fields, detail: body && body.detail });
}

export function networkError() {
  return new ApiError("Cannot reach the server: check that it is running and that your network is up", { status: 0 });
}

async function parseBody(resp) {
  const type = resp.headers.get("content-type") || "";
  if (type.includes("json")) {
    try {
      return await resp.json();
    } catch {
      return null;
    }
  }
  const text = await resp.text().catch(() => "");
  return text ? { detail: text.slice(0, 300) } : null;
}

function notifyAuth(err) {
  if (err.status === 401) for (const fn of authListeners) fn(err);
}

export async function request(method, path, { query, body, headers = {}, raw = false, signal } = {}) {
  let resp;
  try {
    resp = await fetch(apiUrl(path, query), {
      method,
      body,
      signal,
      headers: { Accept: "application/json", ...authHeaders(), ...headers },
    });
  } catch (e) {
    if (e.name === "AbortError") throw e;
    throw networkError();
  }
  if (!resp.ok) {
    const err = errorFromResponse(resp.status, await parseBody(resp));
    notifyAuth(err);
    throw err;
  }
  if (raw) return resp;
  if (resp.status === 204) return null;
  return parseBody(resp);
}

export const api = {
  listJobs: (query) => request("GET", "v1/jobs", { query }),
  getJob: (id) => request("GET", `v1/jobs/${encodeURIComponent(id)}`),
  cancelJob: (id) => request("POST", `v1/jobs/${encodeURIComponent(id)}/cancel`),
  deleteJob: (id) => request("DELETE", `v1/jobs/${encodeURIComponent(id)}`),
  curve: (id) => request("GET", `v1/jobs/${encodeURIComponent(id)}/artifacts/curve`),
  paramSchema: () => request("GET", "dashboard/params.json"),
  mesh: (id, signal) =>
    request("GET", `v1/jobs/${encodeURIComponent(id)}/mesh`, {
      query: { format: "stl" },
      headers: { Accept: "model/stl" },
      raw: true,
      signal,
    }),
  preview: (id, which, maxPoints, signal) =>
    request("GET", `v1/jobs/${encodeURIComponent(id)}/preview`, {
      query: { which, max_points: maxPoints },
      headers: { Accept: "application/octet-stream" },
      raw: true,
      signal,
    }),
};

// Multipart upload through XMLHttpRequest: fetch cannot report upload
// progress, and a scan can be hundreds of megabytes.
export function submitJob(formData, { onProgress } = {}) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", apiUrl("v1/jobs"));
    xhr.setRequestHeader("Accept", "application/json");
    for (const [k, v] of Object.entries(authHeaders())) xhr.setRequestHeader(k, v);
    xhr.responseType = "text";
    if (onProgress) xhr.upload.onprogress = (e) => e.lengthComputable && onProgress(e.loaded / e.total);
    xhr.onerror = () => reject(networkError());
    xhr.onload = () => {
      let body = null;
      try {
        body = xhr.responseText ? JSON.parse(xhr.responseText) : null;
      } catch {
        body = xhr.responseText ? { detail: xhr.responseText.slice(0, 300) } : null;
      }
      if (xhr.status >= 200 && xhr.status < 300) resolve(body);
      else {
        const err = errorFromResponse(xhr.status, body);
        notifyAuth(err);
        reject(err);
      }
    };
    xhr.send(formData);
  });
}

// Downloads go through fetch (the key is a header, so a plain link would
// get 401), then hand the blob to the browser under the server's file name.
export async function download(path, query, fallbackName) {
  const resp = await request("GET", path, { query, raw: true, headers: { Accept: "*/*" } });
  const disp = resp.headers.get("content-disposition") || "";
  const m = /filename\*?=(?:UTF-8'')?"?([^";]+)"?/i.exec(disp);
  const name = m ? decodeURIComponent(m[1]) : fallbackName;
  const blob = await resp.blob();
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
  return name;
}
