// One job: live progress, training curve, 3D input/result, parameters,
// downloads, cancel and delete.

import { api, download } from "./api.js";
import { TrainingChart } from "./chart.js";
import {
  ACTIVE_STATES,
  STOP_REASONS,
  stepText,
  TERMINAL_STATES,
  absoluteTime,
  count,
  duration,
  el,
  jobView,
  number,
} from "./format.js";
import { progressBar, stateBadge } from "./jobs_list.js";
import { followEvents } from "./sse.js";

const PREVIEW_POINTS = 200_000;

const STAGE_TO_STATE = { preparing: "preparing", training: "training", synthesising: "synthesising" };

function historyPoints(body) {
  const items = Array.isArray(body) ? body : body?.history || body?.items || body?.evaluations || [];
  return items.map((h) => ({ iteration: h.iteration, loss: h.loss, novelty: h.novelty }));
}

function stat(label, id, value, dataset = {}) {
  return el("div", { class: "stat" }, el("div", { class: "stat-label" }, label), el("div", { class: "stat-value", id, dataset }, value));
}

export function renderJobPage(root, { id, navigate, showError }) {
  let job = null;
  let stream = null;
  let disposed = false;
  let views = null;
  let lastPreviewState = null;
  let paramInfo = null;

  const title = el("h2", { id: "job-title" }, "Job");
  const badgeSlot = el("span", { id: "job-state-slot" });
  const subtitle = el("div", { class: "muted small", id: "job-subtitle" }, id);
  const liveStatus = el("span", { class: "live-status muted small", id: "live-status" });
  const btnCancel = el("button", { class: "secondary", id: "cancel-job", hidden: true }, "Cancel");
  const btnDelete = el("button", { class: "danger", id: "delete-job" }, "Delete");
  const btnPly = el("button", { id: "download-ply", hidden: true }, "Download PLY");
  const btnXyz = el("button", { id: "download-xyz", hidden: true }, "Download XYZ");
  const btnLas = el("button", { id: "download-las", hidden: true, title: "LAS 1.4, colour and fields kept" }, "LAS");
  const btnLaz = el("button", { id: "download-laz", hidden: true, title: "compressed LAS" }, "LAZ");
  const btnE57 = el("button", { id: "download-e57", hidden: true, title: "E57: colour and intensity" }, "E57");
  const errorBox = el("div", { class: "job-error", id: "job-error", role: "alert", hidden: true });
  const barSlot = el("div", { class: "bar-slot" });
  const stats = el("div", { class: "stats", id: "job-stats" });
  const chartCanvas = el("canvas", { id: "training-chart", class: "chart" });
  const paramsTable = el("table", { class: "params", id: "job-params" });
  const summaryBox = el("div", { class: "summary", id: "job-summary" });
  const viewerInput = el("div", { class: "viewer", id: "viewer-input" });
  const viewerResult = el("div", { class: "viewer", id: "viewer-result" });
  const inputCaption = el("div", { class: "muted small", id: "viewer-input-caption" }, "loading…");
  const resultCaption = el("div", { class: "muted small", id: "viewer-result-caption" }, "available when the job has succeeded");
  const colorMode = el(
    "select",
    { id: "color-mode", "aria-label": "Colour points by" },
    el("option", { value: "label" }, "label (sharp / sparse points)"),
    el("option", { value: "displacement" }, "displacement (distance to the input)"),
    el("option", { value: "plain" }, "plain"),
  );
  const resultShows = el(
    "select",
    { id: "result-shows", "aria-label": "The result view shows" },
    el("option", { value: "points" }, "points"),
    el("option", { value: "mesh" }, "mesh"),
    el("option", { value: "both" }, "mesh and points"),
  );
  const resultShowsLabel = el("label", { class: "inline", hidden: true }, "Result shows ", resultShows);
  const legend = el("div", { class: "legend", id: "viewer-legend" });
  const viewerMsg = el("div", { class: "muted", id: "viewer-message", hidden: true });

  root.replaceChildren(
    el(
      "section",
      { class: "card" },
      el(
        "div",
        { class: "toolbar" },
        el("a", { href: "#/", class: "back" }, "← Jobs"),
        title,
        badgeSlot,
        el("span", { class: "spacer" }),
        btnPly,
        btnXyz,
        btnLas,
        btnLaz,
        btnE57,
        btnCancel,
        btnDelete,
      ),
      subtitle,
      errorBox,
      el("div", { class: "progress-row" }, barSlot, liveStatus),
      stats,
    ),
    el("section", { class: "card" }, el("h3", {}, "Training curve"), chartCanvas),
    el(
      "section",
      { class: "card" },
      el("div", { class: "toolbar" }, el("h3", {}, "Input and result"), el("span", { class: "spacer" }), resultShowsLabel, el("label", { class: "inline" }, "Colour by ", colorMode)),
      viewerMsg,
      el(
        "div",
        { class: "viewers" },
        el("figure", {}, el("figcaption", {}, "Input ", inputCaption), viewerInput),
        el("figure", {}, el("figcaption", {}, "Result ", resultCaption), viewerResult),
      ),
      legend,
      el("div", { class: "muted small" }, "Drag to rotate, scroll to zoom, right-drag to pan; both views move together."),
    ),
    el("section", { class: "card two-col" }, el("div", {}, el("h3", {}, "Parameters"), paramsTable), el("div", {}, el("h3", {}, "Summary"), summaryBox)),
  );

  const chart = new TrainingChart(chartCanvas);

  // ---- rendering -------------------------------------------------------

  function render() {
    const v = jobView(job);
    // a finished job's last progress event is the synthesis one, without a loss
    const lastEval = chart.history[chart.history.length - 1];
    title.textContent = v.inputName;
    const owner = v.raw.owner && v.raw.owner !== "anonymous" ? `owner ${v.raw.owner}` : null;
    subtitle.textContent = [v.label, `job ${v.id}`, v.createdAt ? `created ${absoluteTime(v.createdAt)}` : null, owner].filter(Boolean).join(" · ");
    badgeSlot.replaceChildren(stateBadge(v.state));
    barSlot.replaceChildren(progressBar(v));
    const active = ACTIVE_STATES.includes(v.state);
    btnCancel.hidden = !active;
    btnCancel.disabled = !!job.cancel_requested;
    btnCancel.textContent = job.cancel_requested ? "Canceling…" : "Cancel";
    for (const btn of [btnPly, btnXyz, btnLas, btnLaz, btnE57]) btn.hidden = v.state !== "succeeded";
    errorBox.hidden = !(v.state === "failed" || (v.error && v.state !== "succeeded"));
    errorBox.textContent = v.state === "failed" ? `This job failed: ${v.error || "the worker gave no reason"}` : v.error || "";
    const stop = v.stopReason ? STOP_REASONS[v.stopReason] || v.stopReason : active ? "still running" : "–";
    stats.replaceChildren(
      stat("Stage", "stat-stage", stepText(v) || v.stage || v.state),
      stat("Iteration", "stat-iteration", count(v.iteration)),
      stat("Loss", "stat-loss", number(v.loss ?? lastEval?.loss)),
      stat("Novelty", "stat-novelty", number(v.novelty ?? lastEval?.novelty)),
      stat("Elapsed", "stat-elapsed", duration(v.elapsed)),
      stat("Remaining", "stat-remaining", active && v.remaining !== null ? `~${duration(v.remaining)}` : "–"),
      stat("Stop reason", "stop-reason", stop, { reason: v.stopReason || "" }),
      ...(v.resumedFrom !== null ? [stat("Resumed from", "stat-resumed", `iteration ${count(v.resumedFrom)}`)] : []),
    );
    renderParams(v);
    renderSummary(v);
  }

  // Empty ("auto") parameters show what the mode fills in, from the same
  // description the submit form uses.
  function autoValue(name, v) {
    const f = paramInfo && paramInfo.get(name);
    if (f && f.mode_defaults && f.mode_defaults[v.mode] !== undefined) return `auto: ${f.mode_defaults[v.mode]}`;
    if (f && f.auto_text) return `auto: ${f.auto_text}`;
    return "auto";
  }

  function renderParams(v) {
    const requested = v.params || {};
    paramsTable.replaceChildren(
      el("thead", {}, el("tr", {}, el("th", {}, "parameter"), el("th", {}, "value"))),
      el(
        "tbody",
        {},
        Object.keys(requested).map((n) =>
          el(
            "tr",
            { dataset: { param: n } },
            el("td", {}, n),
            el("td", {}, requested[n] === null || requested[n] === undefined ? el("span", { class: "muted" }, autoValue(n, v)) : String(requested[n])),
          ),
        ),
      ),
    );
  }

  function renderSummary(v) {
    const rows = [];
    const add = (k, val) => val !== undefined && val !== null && val !== "" && rows.push(el("tr", {}, el("th", {}, k), el("td", {}, val)));
    add("input file", v.inputName);
    add("input points", count(v.inputPoints));
    if (v.input.bytes || v.input.size) add("input size", `${count(v.input.bytes || v.input.size)} bytes`);
    add("result points", v.resultPoints !== null ? count(v.resultPoints) : null);
    add("iterations", v.result.iterations !== undefined ? count(v.result.iterations) : null);
    add("training time", v.result.train_seconds !== undefined ? duration(v.result.train_seconds) : null);
    add("device", v.result.device);
    add("stop reason", v.stopReason ? STOP_REASONS[v.stopReason] || v.stopReason : null);
    summaryBox.replaceChildren(el("table", { class: "kv" }, el("tbody", {}, rows)));
  }

  function stopPoint(v) {
    if (!TERMINAL_STATES.includes(v.state) || !v.stopReason) return null;
    const it = v.result.iterations ?? v.iteration;
    return Number.isFinite(it) ? { iteration: it, reason: v.stopReason } : null;
  }

  // ---- data ------------------------------------------------------------

  async function loadHistory() {
    if (disposed) return;
    const v = jobView(job);
    try {
      // the curve artefact exists once the job succeeded; until then the
      // chart is fed from the live events
      const body = v.state === "succeeded" ? await api.curve(id) : { history: chart.history };
      chart.set(historyPoints(body), stopPoint(v), v.maxIterations);
      render();
    } catch (e) {
      if (e.status !== 404 && e.status !== 409) showError(`Cannot load the training curve: ${e.message}`, "history");
      chart.set(chart.history, stopPoint(v), v.maxIterations);
    }
  }

  function applyEvent(msg) {
    let data;
    try {
      data = JSON.parse(msg.data);
    } catch {
      return false;
    }
    if (msg.event === "gone") {
      job = { ...job, state: "canceled" };
      showError("This job was deleted while you were watching it.", "stream");
      return true;
    }
    if (data && data.id && (data.state || data.progress)) {
      job = { ...job, ...data }; // a state/progress snapshot, or the whole resource at "end"
    } else if (data) {
      const progress = data.progress || data;
      const state = data.state || STAGE_TO_STATE[progress.stage] || job.state;
      job = { ...job, state, progress: { ...(job.progress || {}), ...progress }, error: data.error ?? job.error };
    }
    const v = jobView(job);
    // progress carries the latest novelty; a new value means a new evaluation
    const last = chart.history[chart.history.length - 1];
    if (Number.isFinite(v.novelty) && v.state === "training" && (!last || last.novelty !== v.novelty)) {
      chart.add({ iteration: v.iteration, loss: v.loss, novelty: v.novelty });
    }
    render();
    if (TERMINAL_STATES.includes(v.state) || msg.event === "end" || msg.event === "done") {
      finish();
      return true;
    }
    return false;
  }

  async function finish() {
    try {
      job = await api.getJob(id);
    } catch (e) {
      showError(e.message, "job");
    }
    if (disposed) return;
    render();
    liveStatus.textContent = "";
    loadHistory();
    loadPreviews();
  }

  function startStream() {
    stream = followEvents(`v1/jobs/${encodeURIComponent(id)}/events`, {
      onMessage: applyEvent,
      onStatus: (s, info = {}) => {
        if (disposed) return;
        if (s === "open") {
          liveStatus.textContent = "● live";
          liveStatus.className = "live-status small live";
          showError(null, "stream");
        } else if (s === "retrying") {
          liveStatus.textContent = `connection lost, retrying in ${Math.round(info.delay / 1000)} s`;
          liveStatus.className = "live-status small stale";
          showError(`Lost the live connection to the server${info.error ? ` (${info.error.message})` : ""}; retrying. The numbers shown may be out of date.`, "stream");
        } else if (s === "closed" && info.error) {
          liveStatus.textContent = "not live";
          liveStatus.className = "live-status small stale";
          showError(info.error.message, "stream");
        }
      },
    });
  }

  // ---- 3D --------------------------------------------------------------

  async function ensureViews() {
    if (views) return views;
    const mod = await import("./viewer.js");
    if (!mod.webglAvailable()) {
      viewerMsg.hidden = false;
      viewerMsg.textContent = "This browser cannot show the 3D view (WebGL is turned off or unsupported). Downloads still work.";
      return null;
    }
    const a = new mod.CloudViewer(viewerInput);
    const b = new mod.CloudViewer(viewerResult);
    a.linkWith(b);
    views = { mod, input: a, result: b, frame: null };
    resultShows.addEventListener("change", () => showResultAs(views));
    colorMode.addEventListener("change", () => {
      views.input.setColorMode(colorMode.value === "displacement" ? "plain" : colorMode.value);
      views.result.setColorMode(colorMode.value);
      renderLegend();
    });
    return views;
  }

  function renderLegend() {
    const mode = colorMode.value;
    const v = jobView(job);
    if (mode === "label") {
      const pos = v.mode === "sparse" ? "sparse region" : v.mode === "sharp" ? "sharp feature" : "positive";
      legend.replaceChildren(
        el("span", { class: "swatch", style: "background:#f97316" }),
        ` ${pos} `,
        el("span", { class: "swatch", style: "background:#94a3b8" }),
        " other points (result points take the label of their nearest input point)",
      );
    } else if (mode === "displacement" && views) {
      const max = views.result.dispScale;
      legend.replaceChildren(
        "0 ",
        el("span", { class: "ramp" }),
        ` ≥ ${number(max, 3)} (distance from a result point to the nearest input point, in input units)`,
      );
    } else legend.replaceChildren();
  }

  async function loadOne(which, caption) {
    const resp = await api.preview(id, which, PREVIEW_POINTS);
    const data = await views.mod.readPreview(resp);
    caption.textContent = data.total > data.count ? `showing ${count(data.count)} of ${count(data.total)} points` : `${count(data.count)} points`;
    return data;
  }

  function showResultAs(vw) {
    vw.result.showMesh(resultShows.value !== "points", resultShows.value !== "mesh");
  }

  async function loadMesh(vw) {
    try {
      const { corners, triangles } = await vw.mod.readStl(await api.mesh(id));
      if (disposed) return;
      vw.result.setMesh(corners, vw.frame);
      showResultAs(vw);
      resultCaption.textContent += `; mesh (${jobView(job).mesh.replace("_", " ")}): ${count(triangles)} triangles`;
      resultShowsLabel.hidden = false;
      viewerResult.dataset.mesh = "1";
    } catch (e) {
      resultCaption.textContent += `; the mesh cannot be shown: ${e.message}`;
    }
  }

  async function loadPreviews() {
    const v = jobView(job);
    const key = TERMINAL_STATES.includes(v.state) ? v.state : "active";
    if (lastPreviewState === key) return;
    lastPreviewState = key;
    if (v.state === "failed" || v.state === "canceled") {
      resultCaption.textContent = `no result: the job ${v.state === "failed" ? "failed" : "was canceled"}`;
    }
    try {
      const vw = await ensureViews();
      if (!vw || disposed) return;
      const input = await loadOne("input", inputCaption);
      if (disposed) return;
      if (!vw.frame) vw.frame = vw.mod.frameOf(input.positions);
      if (v.mode === "denoise" && !input.labels) colorMode.value = "displacement";
      vw.input.setCloud(input, vw.frame);
      vw.input.setColorMode(colorMode.value === "displacement" ? "plain" : colorMode.value);
      if (v.state === "succeeded") {
        const result = await loadOne("result", resultCaption);
        if (disposed) return;
        vw.result.setCloud(result, vw.frame);
        vw.result.setColorMode(colorMode.value);
        viewerResult.dataset.loaded = "1";
        if (v.mesh) await loadMesh(vw);
      }
      viewerInput.dataset.loaded = "1";
      renderLegend();
    } catch (e) {
      lastPreviewState = null;
      inputCaption.textContent = "";
      viewerMsg.hidden = false;
      viewerMsg.textContent = `Cannot show the 3D preview: ${e.message}`;
    }
  }

  // ---- actions ---------------------------------------------------------

  btnCancel.addEventListener("click", async () => {
    btnCancel.disabled = true;
    try {
      job = await api.cancelJob(id).then((j) => (j && j.id ? j : api.getJob(id)));
      render();
      if (TERMINAL_STATES.includes(job.state)) finish();
    } catch (e) {
      btnCancel.disabled = false;
      showError(`Cannot cancel: ${e.message}`, "action");
    }
  });

  btnDelete.addEventListener("click", async () => {
    if (!confirm("Delete this job and all its files? This cannot be undone.")) return;
    try {
      await api.deleteJob(id);
      navigate("#/");
    } catch (e) {
      showError(`Cannot delete: ${e.message}`, "action");
    }
  });

  for (const [btn, fmt] of [
    [btnPly, "ply"],
    [btnXyz, "xyz"],
    [btnLas, "las"],
    [btnLaz, "laz"],
    [btnE57, "e57"],
  ]) {
    btn.addEventListener("click", async () => {
      btn.disabled = true;
      try {
        await download(`v1/jobs/${encodeURIComponent(id)}/result`, { format: fmt }, `${id}.${fmt}`);
      } catch (e) {
        showError(`Download failed: ${e.message}`, "action");
      } finally {
        btn.disabled = false;
      }
    });
  }

  // ---- start -----------------------------------------------------------

  api
    .paramSchema()
    .then((schema) => {
      paramInfo = new Map(schema.fields.map((f) => [f.name, f]));
      if (job && !disposed) render();
    })
    .catch(() => {}); // the table then just says "auto"

  api
    .getJob(id)
    .then((j) => {
      if (disposed) return;
      job = j;
      render();
      loadHistory();
      loadPreviews();
      if (ACTIVE_STATES.includes(job.state)) startStream();
    })
    .catch((e) => {
      title.textContent = "Job not available";
      errorBox.hidden = false;
      errorBox.textContent = e.message;
    });

  return () => {
    disposed = true;
    if (stream) stream.stop();
    chart.destroy();
    if (views) {
      views.input.dispose();
      views.result.dispose();
    }
  };
}
