// Live charts of the running scan from /ws/telemetry: the errors of Algorithm 1 against their
// thresholds, the contact state, the loop's rate and the QP's solve time, and which QP
// constraints hold the probe back. x is the control step of the scan.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { CONTACT_NAMES, type Telemetry } from "./api";
import "./panels.css";

/** Samples kept per chart: trimmed back to KEEP once MAX_KEPT is passed (amortised, no per-message copy). */
const KEEP = 1500;
const MAX_KEPT = 1800;
/** The charts redraw at most this often [ms] (≈ 10 Hz). */
const REDRAW_MS = 100;
const CHART_HEIGHT_PX = 130;
const CONTACT_HEIGHT_PX = 120;
/** On a short screen (1280x800) the charts are lower, so that all of them are in view beside
 * the B-scans during a scan. */
const SHORT_SCREEN_PX = 950;
const SHORT_FACTOR = 0.66;

function heightFor(height_px: number): number {
  return window.innerHeight < SHORT_SCREEN_PX ? Math.round(height_px * SHORT_FACTOR) : height_px;
}
const FALLBACK_WIDTH_PX = 400;

const TEXT = "#d8dde6";
const GRID = "rgba(216, 221, 230, 0.10)";
const TICKS = "rgba(216, 221, 230, 0.30)";
const THRESHOLD = "#c8ccd4";
const CONTACT_COLOURS: Record<number, string> = { 1: "#8a8f98", 2: "#e0a526", 3: "#2e9e5b" };

/** A finite number, or null (absent, null, NaN, a string). */
function num(v: unknown): number | null {
  return typeof v === "number" && Number.isFinite(v) ? v : null;
}

function fmt(digits: number) {
  return (_u: uPlot, v: number | null) => (v == null ? "—" : v.toFixed(digits));
}

/** Nice y ticks (1-2-5 steps) over the scale, at least Y_TICK_GAP_PX apart and never fewer than
 * two: uPlot's own choice left small charts (a few mm of depth error) without a single label. */
const Y_TICK_GAP_PX = 18;

function niceStep(range: number, span_px: number): number {
  const raw = (range * Y_TICK_GAP_PX) / Math.max(1, span_px);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 2.5, 5, 10]) if (m * mag >= raw) return m * mag;
  return 10 * mag;
}

function ySplits(u: uPlot, _axisIdx: number, min: number, max: number): number[] {
  if (!(Number.isFinite(min) && Number.isFinite(max)) || max <= min) return [];
  const span_px = Math.max(1, u.bbox.height / (window.devicePixelRatio || 1));
  const step = niceStep(max - min, span_px);
  const out: number[] = [];
  for (let v = Math.ceil(min / step - 1e-9) * step; v <= max + 1e-9 * step; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  const ticks = out.length < 2 ? [min, max] : out;
  u.root.dataset.yTicks = String(ticks.length); // what the tests read: ticks drawn on the y axis
  return ticks;
}

function yValues(_u: uPlot, splits: number[]): string[] {
  const step = splits.length > 1 ? Math.abs(splits[1] - splits[0]) : Math.abs(splits[0] ?? 1) || 1;
  const digits = step >= 1 ? 0 : Math.min(4, Math.ceil(-Math.log10(step) - 1e-9));
  return splits.map((v) => v.toFixed(digits));
}

/** A y range around the data with a margin, and a fixed one without data or with a flat line
 * (uPlot gives such a scale no extent, hence no ticks). */
function yRange(floor: [number, number]): uPlot.Range.Function {
  return (_u: uPlot, min: number | null, max: number | null): uPlot.Range.MinMax => {
    if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return floor;
    const span = max - min;
    const pad = span > 0 ? 0.08 * span : Math.max(Math.abs(max) * 0.1, (floor[1] - floor[0]) / 2);
    return [min - pad, max + pad];
  };
}

function axis(label: string, extra: Partial<uPlot.Axis> = {}): uPlot.Axis {
  return {
    label,
    stroke: TEXT,
    font: "11px system-ui, sans-serif",
    labelFont: "11px system-ui, sans-serif",
    labelSize: 16,
    size: 48,
    gap: 3,
    grid: { stroke: GRID, width: 1 },
    ticks: { stroke: TICKS, width: 1, size: 4 },
    ...extra,
  };
}

/** A y axis: axis() with the nice ticks above (the x axis keeps uPlot's own). */
function yAxis(label: string, extra: Partial<uPlot.Axis> = {}): uPlot.Axis {
  return axis(label, { splits: ySplits, values: yValues, ...extra });
}

const X_AXIS = axis("step", { size: 30 });

/** The columns of the charts, one entry per control step. */
class Columns {
  step: number[] = [];
  orientation: (number | null)[] = [];
  orientationThr: (number | null)[] = [];
  image_px: (number | null)[] = [];
  imageThr_px: (number | null)[] = [];
  depth_mm: (number | null)[] = [];
  err3d_mm: (number | null)[] = [];
  contact: (number | null)[] = [];
  loop_hz: (number | null)[] = [];
  solve_ms: (number | null)[] = [];

  private all(): unknown[][] {
    return [this.step, this.orientation, this.orientationThr, this.image_px, this.imageThr_px, this.depth_mm, this.err3d_mm, this.contact, this.loop_hz, this.solve_ms];
  }

  get length(): number {
    return this.step.length;
  }

  /** Drops the oldest samples once MAX_KEPT is passed. */
  trim(): boolean {
    if (this.step.length <= MAX_KEPT) return false;
    const drop = this.step.length - KEEP;
    for (const c of this.all()) c.splice(0, drop);
    return true;
  }

  clear(): void {
    for (const c of this.all()) c.length = 0;
  }
}

interface Chart {
  cell: HTMLElement;
  plot: uPlot;
  height_px: number;
  data: () => uPlot.AlignedData;
  width_px: number;
}

/** Live uPlot charts of the telemetry of the current scan and its active-constraint counts. */
export class LivePlots {
  private readonly cols = new Columns();
  private readonly charts: Chart[] = [];
  private readonly twinNote: HTMLElement;
  private readonly chipsNow: HTMLElement;
  private readonly countsList: HTMLElement;
  private scanId: string | null = null;
  private lastStep = -Infinity;
  private err3dCount = 0;
  private readonly counts = new Map<string, number>();
  private current: string[] = [];
  private shownConstraints = "";
  private shownCounts = "";
  private scheduled = false;
  private lastDraw_ms = -Infinity;

  private readonly visible = new Set<Element>();
  private readonly stale = new Set<Element>();
  private readonly seen = new IntersectionObserver((entries) => {
    for (const e of entries) {
      if (e.isIntersecting) this.visible.add(e.target);
      else this.visible.delete(e.target);
      if (e.isIntersecting && this.stale.delete(e.target)) this.schedule();
    }
  });

  constructor(root: HTMLElement) {
    root.classList.add("live-plots");
    const grid = document.createElement("div");
    grid.className = "plot-grid";
    root.append(grid);
    const c = this.cols;
    const thrSeries = (label: string): uPlot.Series => ({ label, stroke: THRESHOLD, width: 1, dash: [6, 4], value: fmt(3), points: { show: false } });
    const line = (label: string, stroke: string, digits: number, scale?: string): uPlot.Series => ({
      label,
      stroke,
      width: 1.5,
      scale,
      value: fmt(digits),
      points: { show: false },
    });

    this.add(grid, "plot-orientation", "orientation error |nᵀm|", CHART_HEIGHT_PX, [line("|nᵀm|", "#4fa3e0", 3), thrSeries("e_o,t")], [X_AXIS, yAxis("|nᵀm| [-]")], () => [c.step, c.orientation, c.orientationThr], { y: { range: yRange([0, 0.1]) } });
    this.add(grid, "plot-image", "image error", CHART_HEIGHT_PX, [line("e_i [px]", "#e07b4f", 2), thrSeries("e_i,t [px]")], [X_AXIS, yAxis("e_i [px]")], () => [c.step, c.image_px, c.imageThr_px], { y: { range: yRange([0, 10]) } });
    this.add(grid, "plot-depth", "depth error", CHART_HEIGHT_PX, [line("depth [mm]", "#b07be0", 3)], [X_AXIS, yAxis("depth [mm]")], () => [c.step, c.depth_mm], { y: { range: yRange([-0.5, 0.5]) } });
    const plot3d = this.add(grid, "plot-3d", "3D error (ground truth)", CHART_HEIGHT_PX, [line("3D [mm]", "#5bc0be", 3)], [X_AXIS, yAxis("3D [mm]")], () => [c.step, c.err3d_mm], { y: { range: yRange([0, 1]) } });
    this.twinNote = document.createElement("div");
    this.twinNote.className = "plot-note";
    this.twinNote.dataset.testid = "plot-3d-note";
    this.twinNote.textContent = "twin only";
    plot3d.cell.append(this.twinNote);
    this.add(
      grid,
      "plot-contact",
      "contact state",
      CONTACT_HEIGHT_PX,
      [
        {
          label: "contact",
          stroke: "rgba(216, 221, 230, 0.6)",
          width: 1,
          paths: uPlot.paths.stepped?.({ align: 1 }),
          value: (_u: uPlot, v: number | null) => (v == null ? "—" : (CONTACT_NAMES[v] ?? String(v))),
          points: { show: false },
        },
      ],
      [X_AXIS, yAxis("", { size: 64, splits: (u: uPlot) => {
        u.root.dataset.yTicks = "3";
        return [1, 2, 3];
      }, values: (_u: uPlot, splits: number[]) => splits.map((v) => CONTACT_NAMES[v] ?? ""), grid: { show: false } })],
      () => [c.step, c.contact],
      { y: { auto: false, range: [0.5, 3.5] } },
      [(u) => this.drawContactBands(u)],
    );
    this.add(
      grid,
      "plot-rates",
      "loop rate and QP solve time",
      CHART_HEIGHT_PX,
      [line("loop [Hz]", "#4fa3e0", 1, "hz"), line("solve [ms]", "#e06c9f", 2, "ms")],
      [X_AXIS, yAxis("loop [Hz]", { scale: "hz" }), yAxis("solve [ms]", { scale: "ms", side: 1, grid: { show: false } })],
      () => [c.step, c.loop_hz, c.solve_ms],
      { hz: { range: yRange([0, 100]) }, ms: { range: yRange([0, 5]) } },
    );

    const panel = document.createElement("div");
    panel.className = "constraints-panel";
    panel.dataset.testid = "active-constraints";
    const title = document.createElement("div");
    title.className = "panel-title";
    title.textContent = "active constraints";
    this.chipsNow = document.createElement("div");
    this.chipsNow.className = "chips";
    this.chipsNow.dataset.testid = "active-constraints-now";
    const countsTitle = document.createElement("div");
    countsTitle.className = "panel-subtitle";
    countsTitle.textContent = "steps active in this scan";
    this.countsList = document.createElement("div");
    this.countsList.className = "chips counts";
    this.countsList.dataset.testid = "active-constraints-counts";
    panel.append(title, this.chipsNow, countsTitle, this.countsList);
    root.append(panel);
    this.renderConstraints();

    if (typeof ResizeObserver !== "undefined") new ResizeObserver(() => this.resize()).observe(root);
    window.addEventListener("resize", () => this.resize()); // a height change alone
  }

  private add(
    parent: HTMLElement,
    testid: string,
    title: string,
    height_px: number,
    series: uPlot.Series[],
    axes: uPlot.Axis[],
    data: () => uPlot.AlignedData,
    scales: uPlot.Scales = {},
    drawAxes: ((u: uPlot) => void)[] = [],
  ): Chart {
    const cell = document.createElement("div");
    cell.className = "plot-cell";
    cell.dataset.testid = testid;
    parent.append(cell);
    this.seen.observe(cell);
    const width_px = cell.clientWidth || FALLBACK_WIDTH_PX;
    const opts: uPlot.Options = {
      title,
      width: width_px,
      height: heightFor(height_px),
      scales: { x: { time: false }, ...scales },
      series: [{ label: "step", value: (_u: uPlot, v: number | null) => (v == null ? "—" : String(v)) }, ...series],
      axes,
      legend: { show: true },
      cursor: { drag: { x: false, y: false, setScale: false }, points: { show: false } },
      hooks: { drawAxes },
    };
    const plot = new uPlot(opts, data(), cell);
    const chart: Chart = { cell, plot, height_px, data, width_px };
    this.charts.push(chart);
    return chart;
  }

  /** The contact timeline as coloured blocks at each state's level (drawn under the line). */
  private drawContactBands(u: uPlot): void {
    const xs = u.data[0];
    const ys = u.data[1];
    const n = xs.length;
    if (n === 0) return;
    const ctx = u.ctx;
    const { left, top, width, height } = u.bbox;
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, width, height);
    ctx.clip();
    let i = 0;
    while (i < n) {
      const state = ys[i];
      let j = i + 1;
      while (j < n && ys[j] === state) j++;
      if (typeof state === "number" && CONTACT_COLOURS[state]) {
        const x0 = u.valToPos(xs[i], "x", true);
        // A run lasts until the next sample (or one step past its last one).
        const x1 = u.valToPos(j < n ? xs[j] : xs[j - 1] + 1, "x", true);
        const y0 = u.valToPos(state + 0.3, "y", true);
        const y1 = u.valToPos(state - 0.3, "y", true);
        ctx.fillStyle = CONTACT_COLOURS[state];
        ctx.fillRect(x0, y0, Math.max(1, x1 - x0), y1 - y0);
      }
      i = j;
    }
    ctx.restore();
  }

  /** Add one telemetry message (only messages with a `step` field carry errors). */
  push(t: Telemetry): void {
    if (t.scan_id && t.scan_id !== this.scanId) {
      if (this.scanId !== null) this.reset();
      this.scanId = t.scan_id;
    }
    const step = num(t.step);
    if (step === null) return;
    if (step < this.lastStep) this.reset(); // a new run of the same scan id: start over
    const constraints = Array.isArray(t.active_constraints) ? t.active_constraints.filter((s): s is string => typeof s === "string") : [];
    this.current = constraints;
    if (step !== this.lastStep) {
      for (const name of new Set(constraints)) this.counts.set(name, (this.counts.get(name) ?? 0) + 1);
    }
    this.lastStep = step;

    const c = this.cols;
    const thr = t.thresholds;
    c.step.push(step);
    c.orientation.push(num(t.orientation_err));
    c.orientationThr.push(num(thr?.orientation));
    c.image_px.push(num(t.image_err_px));
    c.imageThr_px.push(num(thr?.image_px));
    c.depth_mm.push(num(t.depth_err_mm));
    const e3 = num(t.err3d_mm);
    c.err3d_mm.push(e3);
    if (e3 !== null) this.err3dCount += 1;
    const cs = num(t.contact_state);
    c.contact.push(cs === 1 || cs === 2 || cs === 3 ? cs : null);
    c.loop_hz.push(num(t.loop_hz));
    c.solve_ms.push(num(t.solve_ms));
    if (c.trim()) this.err3dCount = c.err3d_mm.reduce<number>((a, v) => a + (v === null ? 0 : 1), 0);
    this.schedule();
  }

  /** Clear every chart (a new scan started: t.scan_id changed — you may detect that yourself in push). */
  reset(): void {
    this.cols.clear();
    this.counts.clear();
    this.current = [];
    this.lastStep = -Infinity;
    this.err3dCount = 0;
    this.schedule();
  }

  /** Resize to the container (call on window resize). */
  resize(): void {
    for (const chart of this.charts) {
      const w = Math.floor(chart.cell.clientWidth);
      const h = heightFor(chart.height_px);
      if (w > 0 && (w !== chart.width_px || h !== chart.plot.height)) {
        chart.width_px = w;
        chart.plot.setSize({ width: w, height: h });
      }
    }
  }

  /** At most one redraw per REDRAW_MS, on an animation frame (none while the page is hidden). */
  private schedule(): void {
    if (this.scheduled) return;
    this.scheduled = true;
    const wait_ms = Math.max(0, REDRAW_MS - (performance.now() - this.lastDraw_ms));
    window.setTimeout(() => requestAnimationFrame(() => this.draw()), wait_ms);
  }

  private draw(): void {
    this.scheduled = false;
    this.lastDraw_ms = performance.now();
    // Charts scrolled out of view wait until they are seen again (the observer redraws them).
    for (const chart of this.charts) {
      if (this.visible.has(chart.cell)) chart.plot.setData(chart.data());
      else this.stale.add(chart.cell);
    }
    this.twinNote.hidden = this.err3dCount > 0;
    this.renderConstraints();
  }

  private renderConstraints(): void {
    const now = this.current.join(" ");
    if (now !== this.shownConstraints || this.chipsNow.childElementCount === 0) {
      this.shownConstraints = now;
      this.chipsNow.replaceChildren(...(this.current.length ? this.current.map((name) => chip(name)) : [none()]));
    }
    const sorted = [...this.counts.entries()].sort((a, b) => b[1] - a[1] || a[0].localeCompare(b[0]));
    const counts = sorted.map(([k, v]) => `${k}:${v}`).join(" ");
    if (counts !== this.shownCounts || this.countsList.childElementCount === 0) {
      this.shownCounts = counts;
      this.countsList.replaceChildren(...(sorted.length ? sorted.map(([name, n]) => chip(name, n)) : [none()]));
    }
  }
}

function chip(name: string, steps?: number): HTMLElement {
  const el = document.createElement("span");
  el.className = "chip";
  el.dataset.name = name;
  el.textContent = steps === undefined ? name : `${name} ${steps}`;
  if (steps !== undefined) el.title = `${name}: active in ${steps} steps of this scan`;
  return el;
}

function none(): HTMLElement {
  const el = document.createElement("span");
  el.className = "none";
  el.textContent = "none";
  return el;
}
