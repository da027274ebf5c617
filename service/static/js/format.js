// Small text helpers shared by the views, plus the job-shape adapter.

export const ACTIVE_STATES = ["queued", "preparing", "training", "synthesising"];
export const TERMINAL_STATES = ["succeeded", "failed", "canceled"];
export const ALL_STATES = [...ACTIVE_STATES, ...TERMINAL_STATES];

export const STOP_REASONS = {
  converged: "converged (novelty stopped improving)",
  time_budget: "time budget used up",
  max_iterations: "iteration budget reached",
  canceled: "canceled",
};

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "dataset") Object.assign(node.dataset, v);
    // through CSSOM: a style attribute would need 'unsafe-inline' in the page's CSP
    else if (k === "style") node.style.cssText = String(v);
    else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else if (v === true) node.setAttribute(k, "");
    else node.setAttribute(k, String(v));
  }
  for (const c of children.flat()) {
    if (c === undefined || c === null || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

export function duration(seconds) {
  if (seconds === null || seconds === undefined || !isFinite(seconds)) return "–";
  const s = Math.max(0, Math.round(seconds));
  if (s < 60) return `${s}s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m}m ${String(s % 60).padStart(2, "0")}s`;
  const h = Math.floor(m / 60);
  return `${h}h ${String(m % 60).padStart(2, "0")}m`;
}

export function count(n) {
  if (n === null || n === undefined) return "–";
  return Number(n).toLocaleString("en-US");
}

export function number(x, digits = 4) {
  if (x === null || x === undefined || !isFinite(x)) return "–";
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return x.toExponential(2);
  return Number(x.toPrecision(digits)).toString();
}

export function bytes(n) {
  if (!n && n !== 0) return "";
  const units = ["B", "KB", "MB", "GB"];
  let i = 0;
  while (n >= 1024 && i < units.length - 1) {
    n /= 1024;
    i += 1;
  }
  return `${n.toFixed(i ? 1 : 0)} ${units[i]}`;
}

export function parseTime(t) {
  if (t === null || t === undefined || t === "") return null;
  if (typeof t === "number") return new Date(t < 1e12 ? t * 1000 : t);
  const d = new Date(t);
  return isNaN(d) ? null : d;
}

export function relativeTime(t, now = Date.now()) {
  const d = parseTime(t);
  if (!d) return "–";
  const s = Math.round((now - d.getTime()) / 1000);
  if (s < 5) return "just now";
  if (s < 60) return `${s}s ago`;
  if (s < 3600) return `${Math.floor(s / 60)} min ago`;
  if (s < 86400) return `${Math.floor(s / 3600)} h ago`;
  return d.toLocaleDateString();
}

export function absoluteTime(t) {
  const d = parseTime(t);
  return d ? d.toLocaleString() : "";
}

// The API's job resource, read defensively: the dashboard must keep working
// if an optional block (progress, input, result) is missing.
export function jobView(job) {
  const p = job.progress || {};
  const input = job.input || {};
  const result = job.result || {};
  const params = job.params || job.parameters || {};
  return {
    id: job.id,
    state: job.state || "queued",
    mode: params.mode || job.mode || "sharp",
    mesh: params.mesh && params.mesh !== "none" ? params.mesh : null,
    label: params.label || job.label || "",
    inputName: input.name || input.filename || job.filename || "(unnamed)",
    inputPoints: input.points ?? input.point_count ?? null,
    resultPoints: result.points ?? result.point_count ?? null,
    iteration: p.iteration ?? 0,
    maxIterations: p.max_iterations ?? params.max_iterations ?? null,
    loss: p.loss ?? null,
    novelty: p.novelty ?? null,
    elapsed: p.elapsed ?? null,
    remaining: p.remaining ?? null,
    stage: p.stage || null,
    step: p.step || null,
    stepFraction: p.step_fraction ?? null,
    stopReason: p.stop_reason || result.stop_reason || null,
    message: p.message || null,
    error: job.error ? (typeof job.error === "string" ? job.error : job.error.message || JSON.stringify(job.error)) : null,
    createdAt: job.created_at ?? job.created ?? null,
    updatedAt: job.updated_at ?? null,
    resumedFrom: job.resumed_from ?? result.resumed_from ?? p.resumed_from ?? null,
    params,
    input,
    result,
    raw: job,
  };
}

// Names of the engine's steps, as the dashboard shows them.
export const STEP_LABELS = {
  reading: "reading",
  outliers: "outlier removal",
  labels: "labels",
  training: "training",
  synthesis: "synthesis",
  post_filter: "post-filter",
  orientation: "orientation",
  mesh: "mesh",
  writing: "writing",
};

// The step under way and the share of its own limit, e.g. "synthesis 40%".
export function stepText(v) {
  if (!v.step || !ACTIVE_STATES.includes(v.state)) return "";
  const name = STEP_LABELS[v.step] || v.step;
  return v.stepFraction !== null ? `${name} ${Math.round(100 * v.stepFraction)}%` : name;
}

// Share of the bar to fill: a finished job is full, a running one shows
// the share of its current step's own limit (training: the larger of its
// time and iteration shares, since whichever limit comes first ends it).
export function progressFraction(v) {
  if (v.state === "succeeded") return 1;
  if (v.state === "queued") return 0;
  const byIter = v.maxIterations ? v.iteration / v.maxIterations : 0;
  // a stopped job's time estimate means nothing any more: show how far it got
  if (v.state === "failed" || v.state === "canceled") return Math.min(1, byIter);
  if (v.stepFraction !== null) return Math.max(0, Math.min(1, v.stepFraction));
  if (v.state === "synthesising") return 0.97;
  let byTime = 0;
  if (v.elapsed !== null && v.remaining !== null && v.elapsed + v.remaining > 0) {
    byTime = v.elapsed / (v.elapsed + v.remaining);
  }
  return Math.max(0, Math.min(0.95, Math.max(byIter, byTime)));
}
