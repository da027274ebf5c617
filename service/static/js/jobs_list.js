// The job list: newest first, filter by state, live by polling.
//
// Polling one list request every few seconds is cheaper for the server
// than one event stream per visible job, and it also picks up jobs other
// stations submitted. It pauses while the tab is hidden.
//
// A station's key lists only its own jobs; an operator key
// (SELFSAMPLE_ADMIN_KEYS) lists everyone's (`scope: "all"`), and then the
// table gets an Owner column: the submitting key's id, never the key.

import { api } from "./api.js";
import {
  ALL_STATES,
  ACTIVE_STATES,
  absoluteTime,
  count,
  duration,
  el,
  jobView,
  progressFraction,
  stepText,
  relativeTime,
} from "./format.js";

const POLL_MS = 2000;
const PAGE = 50;

export function stateBadge(state) {
  return el("span", { class: `badge state-${state}`, dataset: { state } }, state);
}

export function progressBar(v) {
  const frac = progressFraction(v);
  const pct = Math.round(frac * 100);
  return el(
    "div",
    { class: `progress state-${v.state}`, role: "progressbar", "aria-valuemin": 0, "aria-valuemax": 100, "aria-valuenow": pct, title: `${pct}%` },
    el("div", { class: "progress-fill", style: `width:${pct}%` }),
  );
}

function jobItems(body) {
  if (Array.isArray(body)) return { items: body, next: null, total: null };
  return {
    items: body.items || body.jobs || body.data || [],
    next: body.next_offset ?? body.next_cursor ?? body.next ?? null,
    total: body.total ?? null,
    scope: body.scope || "own",
  };
}

const COLUMNS = ["State", "Input", "Points", "Mode", "Progress", "Elapsed / remaining", "Created"];

// Owners are worth a column only when the list spans several keys' jobs.
export function showsOwners(scope, items) {
  return scope === "all" && items.some((j) => j.owner && j.owner !== "anonymous");
}

function row(job, onOpen, withOwner) {
  const v = jobView(job);
  const iter = stepText(v) || (v.iteration ? `${count(v.iteration)} iterations` : "");
  let times = duration(v.elapsed);
  if (v.state === "queued") times = "waiting";
  else if (ACTIVE_STATES.includes(v.state)) {
    times = `${duration(v.elapsed)} · ${v.remaining !== null ? "~" + duration(v.remaining) + " left" : "–"}`;
  }
  const tr = el(
    "tr",
    { class: "job-row", tabindex: 0, dataset: { jobId: v.id, state: v.state }, onclick: () => onOpen(v.id), onkeydown: (e) => e.key === "Enter" && onOpen(v.id) },
    el("td", {}, stateBadge(v.state)),
    el(
      "td",
      { class: "name" },
      el("a", { href: `#/jobs/${encodeURIComponent(v.id)}`, onclick: (e) => e.stopPropagation() }, v.inputName),
      v.label ? el("div", { class: "muted small" }, v.label) : null,
      v.state === "failed" && v.error ? el("div", { class: "row-error small", title: v.error }, v.error) : null,
    ),
    el("td", { class: "num" }, count(v.inputPoints)),
    el("td", {}, v.mode),
    el("td", { class: "progress-cell" }, progressBar(v), el("div", { class: "muted small" }, iter)),
    el("td", { class: "num" }, times),
    el("td", { title: absoluteTime(v.createdAt) }, relativeTime(v.createdAt)),
    withOwner ? el("td", { class: "owner small", title: "the submitting API key's id" }, job.owner || "–") : null,
  );
  return tr;
}

export function renderJobList(root, { query, navigate, showError }) {
  let state = query.get("state") || "";
  let timer = null;
  let limit = PAGE;
  let disposed = false;

  const filter = el(
    "select",
    { id: "state-filter", "aria-label": "Filter by state" },
    el("option", { value: "" }, "all states"),
    ALL_STATES.map((s) => el("option", { value: s, selected: s === state }, s)),
  );
  filter.addEventListener("change", () => {
    state = filter.value;
    // keep the filter in the address so a reload or a shared link keeps it
    history.replaceState(null, "", state ? `#/?state=${state}` : "#/");
    limit = PAGE;
    refresh();
  });
  const tbody = el("tbody", {});
  const headRow = el("tr", {}, COLUMNS.map((h) => el("th", {}, h)));
  const empty = el("p", { class: "empty muted", hidden: true }, "No jobs yet. Submit a scan to start one.");
  const more = el("button", { class: "secondary", hidden: true, onclick: () => ((limit += PAGE), refresh()) }, "Show more");
  const status = el("span", { class: "muted small", id: "list-status" });

  root.replaceChildren(
    el(
      "section",
      { class: "card" },
      el(
        "div",
        { class: "toolbar" },
        el("h2", {}, "Jobs"),
        el("label", { class: "inline" }, "State ", filter),
        status,
        el("span", { class: "spacer" }),
        el("a", { class: "button", href: "#/new", id: "new-job" }, "New job"),
      ),
      el(
        "table",
        { class: "jobs", id: "jobs-table" },
        el(
          "thead",
          {},
          headRow,
        ),
        tbody,
      ),
      empty,
      more,
    ),
  );

  async function refresh() {
    clearTimeout(timer);
    if (disposed) return;
    try {
      const body = await api.listJobs({ state: state || undefined, limit });
      if (disposed) return;
      const { items, next, total, scope } = jobItems(body);
      const withOwner = showsOwners(scope, items);
      headRow.replaceChildren(...[...COLUMNS, ...(withOwner ? ["Owner"] : [])].map((h) => el("th", {}, h)));
      tbody.replaceChildren(...items.map((j) => row(j, (id) => navigate(`#/jobs/${encodeURIComponent(id)}`), withOwner)));
      empty.hidden = items.length > 0;
      empty.textContent = state ? `No ${state} jobs.` : "No jobs yet. Submit a scan to start one.";
      more.hidden = !(next || (total !== null && total > items.length));
      status.textContent = `updated ${new Date().toLocaleTimeString()}`;
      status.classList.remove("stale");
      showError(null, "list");
    } catch (e) {
      if (disposed) return;
      status.textContent = "not updating";
      status.classList.add("stale");
      showError(e.message, "list");
    }
    if (!disposed) timer = setTimeout(tick, POLL_MS);
  }

  function tick() {
    if (document.hidden) timer = setTimeout(tick, POLL_MS);
    else refresh();
  }

  refresh();
  return () => {
    disposed = true;
    clearTimeout(timer);
  };
}
