// Training curve on a plain <canvas>: loss (left axis) and novelty (right
// axis) per evaluation, with the iteration where training stopped marked.
// Hand-drawn because two lines and a marker do not justify a chart library
// in an offline bundle.

import { number, STOP_REASONS } from "./format.js";

const COLORS = {
  loss: "#2563eb",
  novelty: "#d97706",
  grid: "#e5e7eb",
  axis: "#6b7280",
  text: "#374151",
  stop: "#dc2626",
};

function niceTicks(lo, hi, n = 5) {
  if (!(hi > lo)) {
    const pad = Math.abs(lo) * 0.1 || 1;
    lo -= pad;
    hi += pad;
  }
  const raw = (hi - lo) / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const start = Math.floor(lo / step) * step;
  const ticks = [];
  // up to the first tick at or above hi, so every value lies inside the axis
  for (let i = 0; i < 100; i++) {
    const t = Number((start + i * step).toPrecision(12));
    ticks.push(t);
    if (t >= hi - step * 1e-9) break;
  }
  return { lo: ticks[0], hi: ticks[ticks.length - 1], ticks };
}

// Loss usually falls by orders of magnitude: plot log10 when it spans > 20x.
function lossScale(values) {
  const pos = values.filter((v) => v > 0);
  const lo = Math.min(...pos);
  const hi = Math.max(...pos);
  if (pos.length === values.length && pos.length > 1 && hi / lo > 20) {
    const a = Math.floor(Math.log10(lo));
    const b = Math.ceil(Math.log10(hi));
    const ticks = [];
    for (let e = a; e <= b; e++) ticks.push(10 ** e);
    return { log: true, lo: a, hi: b === a ? a + 1 : b, ticks, f: (v) => Math.log10(v) };
  }
  const t = niceTicks(Math.min(...values), Math.max(...values));
  return { log: false, ...t, f: (v) => v };
}

export class TrainingChart {
  constructor(canvas) {
    this.canvas = canvas;
    this.history = [];
    this.stop = null;
    this.maxIterations = null;
    this.hover = null;
    canvas.addEventListener("mousemove", (e) => this._onMove(e));
    canvas.addEventListener("mouseleave", () => {
      this.hover = null;
      this.draw();
    });
    this._resize = new ResizeObserver(() => this.draw());
    this._resize.observe(canvas);
  }

  /** history: [{iteration, loss, novelty}], stop: {iteration, reason} | null */
  set(history, stop = null, maxIterations = null) {
    this.history = (history || []).filter((h) => h && Number.isFinite(h.iteration));
    this.history.sort((a, b) => a.iteration - b.iteration);
    this.stop = stop;
    this.maxIterations = maxIterations;
    this.draw();
    // what is drawn, for tests and assistive tools
    this.canvas.dataset.points = String(this.history.length);
    if (stop) this.canvas.dataset.stopIteration = String(stop.iteration);
    this.canvas.setAttribute("role", "img");
    this.canvas.setAttribute(
      "aria-label",
      `Training curve: ${this.history.length} evaluations` +
        (stop ? `, stopped at iteration ${stop.iteration} (${STOP_REASONS[stop.reason] || stop.reason})` : ""),
    );
  }

  /** Add one evaluation from the live stream, ignoring repeats. */
  add(point) {
    if (!point || !Number.isFinite(point.iteration)) return;
    const last = this.history[this.history.length - 1];
    if (last && last.iteration === point.iteration) {
      this.history[this.history.length - 1] = { ...last, ...point };
    } else if (!last || point.iteration > last.iteration) {
      this.history.push(point);
    }
    this.draw();
  }

  destroy() {
    this._resize.disconnect();
  }

  _layout() {
    const dpr = window.devicePixelRatio || 1;
    const w = this.canvas.clientWidth || 600;
    const h = this.canvas.clientHeight || 260;
    if (this.canvas.width !== Math.round(w * dpr) || this.canvas.height !== Math.round(h * dpr)) {
      this.canvas.width = Math.round(w * dpr);
      this.canvas.height = Math.round(h * dpr);
    }
    const ctx = this.canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return { ctx, w, h, pad: { l: 64, r: 64, t: 28, b: 36 } };
  }

  draw() {
    const { ctx, w, h, pad } = this._layout();
    ctx.clearRect(0, 0, w, h);
    ctx.font = "12px system-ui, sans-serif";
    const pts = this.history;
    const losses = pts.map((p) => p.loss).filter(Number.isFinite);
    const novs = pts.map((p) => p.novelty).filter(Number.isFinite);
    if (!pts.length || (!losses.length && !novs.length)) {
      ctx.fillStyle = COLORS.axis;
      ctx.textAlign = "center";
      ctx.fillText("No evaluations yet: the curve appears after the first one.", w / 2, h / 2);
      return;
    }
    const pw = w - pad.l - pad.r;
    const ph = h - pad.t - pad.b;
    const xMax = Math.max(pts[pts.length - 1].iteration, this.stop?.iteration || 0, 1);
    const xt = niceTicks(0, xMax, 6);
    const X = (it) => pad.l + (it / xt.hi) * pw;
    const ls = losses.length ? lossScale(losses) : null;
    const nt = novs.length ? niceTicks(Math.min(...novs), Math.max(...novs)) : null;
    const YL = (v) => pad.t + ph - ((ls.f(v) - ls.lo) / (ls.hi - ls.lo || 1)) * ph;
    const YN = (v) => pad.t + ph - ((v - nt.lo) / (nt.hi - nt.lo || 1)) * ph;

    // grid and axes
    ctx.strokeStyle = COLORS.grid;
    ctx.lineWidth = 1;
    ctx.fillStyle = COLORS.text;
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const t of xt.ticks) {
      const x = X(t);
      ctx.beginPath();
      ctx.moveTo(x, pad.t);
      ctx.lineTo(x, pad.t + ph);
      ctx.stroke();
      ctx.fillText(number(t, 3), x, pad.t + ph + 6);
    }
    ctx.fillText("iteration", pad.l + pw / 2, h - 14);
    ctx.textBaseline = "middle";
    if (ls) {
      ctx.textAlign = "right";
      ctx.fillStyle = COLORS.loss;
      for (const t of ls.ticks) {
        const y = YL(t);
        if (y < pad.t - 1 || y > pad.t + ph + 1) continue;
        ctx.strokeStyle = COLORS.grid;
        ctx.beginPath();
        ctx.moveTo(pad.l, y);
        ctx.lineTo(pad.l + pw, y);
        ctx.stroke();
        ctx.fillText(number(t, 3), pad.l - 6, y);
      }
    }
    if (nt) {
      ctx.textAlign = "left";
      ctx.fillStyle = COLORS.novelty;
      for (const t of nt.ticks) ctx.fillText(number(t, 3), pad.l + pw + 6, YN(t));
    }
    ctx.strokeStyle = COLORS.axis;
    ctx.strokeRect(pad.l, pad.t, pw, ph);

    const line = (key, Y, color) => {
      ctx.strokeStyle = color;
      ctx.fillStyle = color;
      ctx.lineWidth = 2;
      ctx.beginPath();
      let started = false;
      for (const p of pts) {
        if (!Number.isFinite(p[key])) continue;
        const x = X(p.iteration);
        const y = Y(p[key]);
        if (!started) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
        started = true;
      }
      ctx.stroke();
      for (const p of pts) {
        if (!Number.isFinite(p[key])) continue;
        ctx.beginPath();
        ctx.arc(X(p.iteration), Y(p[key]), 2.5, 0, Math.PI * 2);
        ctx.fill();
      }
    };
    if (ls) line("loss", YL, COLORS.loss);
    if (nt) line("novelty", YN, COLORS.novelty);

    // the stop point
    if (this.stop && Number.isFinite(this.stop.iteration)) {
      const x = X(this.stop.iteration);
      ctx.save();
      ctx.strokeStyle = COLORS.stop;
      ctx.setLineDash([5, 4]);
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(x, pad.t);
      ctx.lineTo(x, pad.t + ph);
      ctx.stroke();
      ctx.restore();
      ctx.fillStyle = COLORS.stop;
      ctx.textBaseline = "bottom";
      const text = `stopped at ${this.stop.iteration}: ${STOP_REASONS[this.stop.reason] || this.stop.reason || ""}`;
      ctx.textAlign = x > pad.l + pw * 0.6 ? "right" : "left";
      ctx.fillText(text, x + (ctx.textAlign === "right" ? -4 : 4), pad.t - 4);
    }

    // legend
    ctx.textBaseline = "middle";
    ctx.textAlign = "left";
    let lx = pad.l;
    for (const [name, color, on] of [["loss (Chamfer)" + (ls?.log ? ", log scale" : ""), COLORS.loss, !!ls], ["novelty", COLORS.novelty, !!nt]]) {
      if (!on) continue;
      ctx.fillStyle = color;
      ctx.fillRect(lx, 8, 14, 4);
      ctx.fillStyle = COLORS.text;
      ctx.fillText(name, lx + 18, 10);
      lx += ctx.measureText(name).width + 40;
    }

    if (this.hover) this._drawHover(ctx, X, pad, ph, w);
    this._geom = { X, pad, pw };
  }

  _drawHover(ctx, X, pad, ph, w) {
    const p = this.hover;
    const x = X(p.iteration);
    ctx.strokeStyle = COLORS.axis;
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(x, pad.t);
    ctx.lineTo(x, pad.t + ph);
    ctx.stroke();
    const lines = [`iteration ${p.iteration}`, `loss ${number(p.loss)}`, `novelty ${number(p.novelty)}`];
    const bw = Math.max(...lines.map((l) => ctx.measureText(l).width)) + 12;
    const bx = Math.min(x + 8, w - bw - 4);
    ctx.fillStyle = "rgba(255,255,255,0.95)";
    ctx.strokeStyle = COLORS.axis;
    ctx.fillRect(bx, pad.t + 6, bw, 52);
    ctx.strokeRect(bx, pad.t + 6, bw, 52);
    ctx.fillStyle = COLORS.text;
    ctx.textAlign = "left";
    lines.forEach((l, i) => ctx.fillText(l, bx + 6, pad.t + 16 + i * 16));
  }

  _onMove(e) {
    if (!this._geom || !this.history.length) return;
    const rect = this.canvas.getBoundingClientRect();
    const mx = e.clientX - rect.left;
    let best = null;
    let bestD = Infinity;
    for (const p of this.history) {
      const d = Math.abs(this._geom.X(p.iteration) - mx);
      if (d < bestD) {
        bestD = d;
        best = p;
      }
    }
    this.hover = bestD < 40 ? best : null;
    this.draw();
  }
}
