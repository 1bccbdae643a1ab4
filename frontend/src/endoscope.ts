// The live endoscope view: the camera's frames, the path being drawn (or scanned) and the probe.
// Pointer events on the canvas edit the path (path_editor.ts) while no scan runs.

import { RateMeter, type FrameHeader, type Overlay, type PathCheck } from "./api";
import { placeLabels, segmentLabel, segmentVerdicts, unreachableRanges, rangeText, type PlacedLabel } from "./check_labels";
import { outsideRect, PathEditor, type Point, type Tool } from "./path_editor";

const COLOURS = {
  drawn: "#f5f7fa",
  vertex: "#ffd23f",
  desired: "#ffd23f",
  covered: "#2e9e5b",
  target: "#ff7a3d",
  probe: "#35c4f0",
  rect: "#35c4f0",
  unreachable: "rgba(235, 64, 52, 0.55)",
  reason: "#ff8f85",
  ok: "#7fd69f",
  outside: "#ff4d40",
};

export class EndoscopeView {
  private ctx: CanvasRenderingContext2D;
  private bitmap: ImageBitmap | null = null;
  private decoding = false;
  private pending: { header: FrameHeader; image: Blob } | null = null;
  private overlay: Overlay | null = null;
  private check: PathCheck | null = null;
  private dirty = true;
  private hover: Point | null = null;
  readonly meter = new RateMeter(2000);
  frames = 0;
  lastSeq = -1;
  /** performance.now() of the last frames drawn (for the benchmark's intervals). */
  readonly drawTimes: number[] = [];
  /** Camera seq of the last frames drawn, beside drawTimes. */
  readonly drawSeqs: number[] = [];
  /** Frames the browser never drew (a newer one came while one was decoding). */
  skipped = 0;
  tool: Tool = "points";
  /** True while a scan runs: the drawn path is locked, the scan's overlay is shown. */
  scanning = false;
  /** True while the path set on the tissue is shown: the first press on the image (a new
   * drawing, the operator's choice) calls onDrawAgain first. */
  locked = false;
  onDrawAgain: () => void = () => {};
  /** The drawn segment of each checked point (the check's labels), when known. */
  segmentOf: number[] | null = null;
  /** The check's labels as last placed, in frame pixels (for the tests). */
  labels: PlacedLabel[] = [];
  /** Indices of the drawn points outside the visibility rectangle. */
  outside: number[] = [];

  constructor(
    private canvas: HTMLCanvasElement,
    private editor: PathEditor,
  ) {
    const ctx = canvas.getContext("2d");
    if (!ctx) throw new Error("no 2D canvas");
    this.ctx = ctx;
    this.bindPointer();
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
    const loop = () => {
      if (this.dirty) this.render();
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  /** A /ws/frames message: decode off the main path, draw at the next animation frame. */
  showFrame(header: FrameHeader, image: Blob): void {
    if (this.decoding) {
      if (this.pending) this.skipped += 1;
      this.pending = { header, image };
      return;
    }
    this.decoding = true;
    createImageBitmap(image)
      .then((bitmap) => {
        this.bitmap?.close();
        this.bitmap = bitmap;
        this.overlay = header.overlay;
        this.lastSeq = header.seq;
        this.frames += 1;
        this.meter.tick();
        this.drawTimes.push(performance.now());
        this.drawSeqs.push(header.seq);
        if (this.drawTimes.length > 1200) {
          this.drawTimes.splice(0, 600);
          this.drawSeqs.splice(0, 600);
        }
        this.dirty = true;
      })
      .catch(() => {
        this.skipped += 1;
      })
      .finally(() => {
        this.decoding = false;
        const next = this.pending;
        this.pending = null;
        if (next) this.showFrame(next.header, next.image);
      });
  }

  /** Frames drawn per second in this browser. */
  fps(): number {
    return this.meter.rate();
  }

  setCheck(check: PathCheck | null): void {
    this.check = check;
    this.dirty = true;
  }

  invalidate(): void {
    this.markOutside();
    this.dirty = true;
  }

  /** The drawn points outside the visibility rectangle, known at once (in the edit's own task,
   * not at the next animation frame, which a busy page may not get for a while). */
  private markOutside(): void {
    this.outside = outsideRect(this.editor.points, this.editor.rect);
    this.canvas.dataset.outside = String(this.outside.length);
  }

  private resize(): void {
    const ratio = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * ratio));
    const h = Math.max(1, Math.round(this.canvas.clientHeight * ratio));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
      this.dirty = true;
    }
  }

  /** Canvas CSS pixels to frame pixels. */
  private toFrame(event: PointerEvent | MouseEvent): Point {
    const box = this.canvas.getBoundingClientRect();
    return [
      ((event.clientX - box.left) * this.editor.width_px) / box.width,
      ((event.clientY - box.top) * this.editor.height_px) / box.height,
    ];
  }

  private bindPointer(): void {
    const c = this.canvas;
    c.addEventListener("contextmenu", (e) => {
      e.preventDefault();
      if (this.scanning) return;
      const i = this.editor.pick(this.toFrame(e));
      if (i >= 0) this.editor.deletePoint(i);
    });
    c.addEventListener("pointerdown", (e) => {
      if (this.scanning || e.button !== 0) return;
      if (this.locked) this.onDrawAgain();
      const p = this.toFrame(e);
      c.setPointerCapture(e.pointerId);
      switch (this.tool) {
        case "points": {
          const i = this.editor.pick(p);
          if (i >= 0) this.editor.beginDrag(i);
          else this.editor.addPoint(p);
          break;
        }
        case "freehand":
          this.editor.beginStroke(p);
          break;
        case "edit": {
          const i = this.editor.pick(p);
          if (i >= 0) {
            this.editor.beginDrag(i);
          } else {
            this.editor.insertPoint(p);
            const j = this.editor.pick(p);
            if (j >= 0) this.editor.beginDrag(j);
          }
          break;
        }
        case "rect":
          this.editor.beginRect(p);
          break;
      }
      this.dirty = true;
    });
    c.addEventListener("pointermove", (e) => {
      const p = this.toFrame(e);
      this.hover = p;
      if (this.editor.stroking) this.editor.extendStroke(p);
      else if (this.editor.draggingIndex >= 0) this.editor.drag(p);
      else if (this.tool === "rect") this.editor.dragRect(p);
      this.dirty = true;
    });
    const end = () => {
      if (this.editor.stroking) this.editor.endStroke();
      if (this.editor.draggingIndex >= 0) this.editor.endDrag();
      if (this.tool === "rect") this.editor.endRect();
      this.dirty = true;
    };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("pointerleave", () => {
      this.hover = null;
      this.dirty = true;
    });
    c.addEventListener("dblclick", (e) => {
      if (this.scanning || this.tool !== "edit") return;
      const i = this.editor.pick(this.toFrame(e));
      if (i >= 0) this.editor.deletePoint(i);
    });
  }

  private render(): void {
    this.dirty = false;
    const { ctx, canvas, editor } = this;
    const sx = canvas.width / editor.width_px;
    const sy = canvas.height / editor.height_px;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#050607";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (this.bitmap) ctx.drawImage(this.bitmap, 0, 0, canvas.width, canvas.height);
    else {
      ctx.fillStyle = "#8a8f98";
      ctx.font = `${14 * (window.devicePixelRatio || 1)}px system-ui, sans-serif`;
      ctx.fillText("waiting for the endoscope's frames…", 16 * sx, 30 * sy);
    }
    // Everything below in frame pixels; line widths in device pixels.
    ctx.setTransform(sx, 0, 0, sy, 0, 0);
    const px = 1 / Math.min(sx, sy) * (window.devicePixelRatio || 1);
    this.drawRect(px);
    const o = this.overlay;
    if (this.scanning && o && o.path_px.length) {
      this.drawScan(o, px);
    } else {
      if (o && o.path_px.length && editor.points.length === 0) {
        // The set path where it lies in the image now (e.g. after a scan moved the camera):
        // the next Start scans it while locked; dimmed while a new one is being drawn.
        ctx.globalAlpha = this.locked ? 1 : 0.45;
        polyline(ctx, o.path_px, COLOURS.desired, (this.locked ? 2.2 : 1.5) * px, [6 * px, 4 * px]);
        ctx.globalAlpha = 1;
      }
      this.drawCheck(px);
      this.drawDrawn(px);
    }
  }

  private drawRect(px: number): void {
    const [u0, v0, u1, v1] = this.editor.rect;
    const ctx = this.ctx;
    ctx.strokeStyle = COLOURS.rect;
    ctx.lineWidth = 1.2 * px;
    ctx.setLineDash([5 * px, 4 * px]);
    ctx.strokeRect(u0, v0, u1 - u0, v1 - v0);
    ctx.setLineDash([]);
  }

  private drawDrawn(px: number): void {
    const ctx = this.ctx;
    const pts = this.editor.points;
    if (pts.length > 1) polyline(ctx, pts, COLOURS.drawn, 2 * px);
    // Points outside the visibility rectangle, marked as they are drawn.
    this.markOutside();
    for (const i of this.outside) {
      const [u, v] = pts[i];
      const r = 7 * px;
      ctx.strokeStyle = COLOURS.outside;
      ctx.lineWidth = 2 * px;
      ctx.beginPath();
      ctx.arc(u, v, r, 0, 2 * Math.PI);
      ctx.moveTo(u - r * 0.7, v - r * 0.7);
      ctx.lineTo(u + r * 0.7, v + r * 0.7);
      ctx.moveTo(u + r * 0.7, v - r * 0.7);
      ctx.lineTo(u - r * 0.7, v + r * 0.7);
      ctx.stroke();
    }
    pts.forEach((p, i) => {
      ctx.beginPath();
      ctx.arc(p[0], p[1], (i === 0 ? 4.5 : 3.5) * px, 0, 2 * Math.PI);
      ctx.fillStyle = i === 0 ? "#2e9e5b" : COLOURS.vertex;
      ctx.fill();
    });
    if (this.hover && !this.scanning && this.tool !== "rect" && this.editor.pick(this.hover) >= 0) {
      const p = this.editor.points[this.editor.pick(this.hover)];
      ctx.beginPath();
      ctx.arc(p[0], p[1], 7 * px, 0, 2 * Math.PI);
      ctx.strokeStyle = "#ffffff";
      ctx.lineWidth = 1.2 * px;
      ctx.stroke();
    }
  }

  private drawCheck(px: number): void {
    const check = this.check;
    if (!check || !check.points_px?.length) {
      this.publishLabels([]);
      return;
    }
    const ctx = this.ctx;
    // The checked points where they lie now: the set path's projection in this frame when it
    // is the path checked (same points), else the check's own (this frame: nothing moved).
    const o = this.overlay;
    const now = o && this.editor.points.length === 0 && o.path_px.length === check.points_px.length;
    const pts = now ? o.path_px : check.points_px;
    for (const s of check.stretches) {
      if (s.reachable) continue;
      const seg = pts.slice(s.first, s.last + 1);
      if (seg.length === 1) dot(ctx, seg[0], 6 * px, COLOURS.unreachable);
      else polyline(ctx, seg, COLOURS.unreachable, 10 * px);
    }
    // One label per drawn segment (or per out-of-reach range when the segments are unknown).
    ctx.font = `${12 * px}px system-ui, sans-serif`;
    const items: { text: string; anchor: [number, number]; w: number; h: number; bad: boolean }[] = [];
    const add = (text: string, at: number[], bad: boolean) =>
      items.push({ text, anchor: [at[0], at[1]], w: ctx.measureText(text).width + 6 * px, h: 16 * px, bad });
    if (this.segmentOf && this.segmentOf.length === pts.length) {
      for (const v of segmentVerdicts(check, this.segmentOf)) {
        add(segmentLabel(v), pts[v.indices[Math.floor(v.indices.length / 2)]], v.unreachable > 0);
      }
    } else {
      for (const r of unreachableRanges(check)) add(`${rangeText(r)}: ${r.reason}`, pts[Math.floor((r.first + r.last) / 2)], true);
    }
    const placed = placeLabels(items, this.editor.width_px, this.editor.height_px, 3 * px);
    placed.forEach((l, i) => {
      const colour = items[i].bad ? COLOURS.reason : COLOURS.ok;
      ctx.strokeStyle = colour;
      ctx.lineWidth = 1 * px;
      ctx.beginPath();
      ctx.moveTo(l.anchor[0], l.anchor[1]);
      const cx = Math.min(Math.max(l.anchor[0], l.x), l.x + l.w);
      const cy = Math.min(Math.max(l.anchor[1], l.y), l.y + l.h);
      ctx.lineTo(cx, cy);
      ctx.stroke();
      ctx.fillStyle = "rgba(10, 12, 16, 0.85)";
      ctx.fillRect(l.x, l.y, l.w, l.h);
      ctx.fillStyle = colour;
      ctx.fillText(l.text, l.x + 3 * px, l.y + 12 * px);
    });
    this.publishLabels(placed);
  }

  private publishLabels(placed: PlacedLabel[]): void {
    this.labels = placed;
    const w = window as unknown as { __octscanLabels: unknown };
    w.__octscanLabels = {
      width_px: this.editor.width_px,
      height_px: this.editor.height_px,
      labels: placed.map((l) => ({ text: l.text, x: l.x, y: l.y, w: l.w, h: l.h, free: l.free })),
    };
  }

  private drawScan(o: Overlay, px: number): void {
    const ctx = this.ctx;
    polyline(ctx, o.path_px, COLOURS.desired, 1.8 * px, [6 * px, 4 * px]);
    if (o.covered) {
      // Runs of covered points, thick green: the part scanned in contact.
      let run: number[][] = [];
      const flush = () => {
        if (run.length > 1) polyline(ctx, run, COLOURS.covered, 5 * px);
        else if (run.length === 1) dot(ctx, run[0], 3 * px, COLOURS.covered);
        run = [];
      };
      o.path_px.forEach((p, i) => {
        if (o.covered![i]) run.push(p);
        else flush();
      });
      flush();
    }
    if (o.k !== null && o.path_px[o.k]) {
      const p = o.path_px[o.k];
      ctx.beginPath();
      ctx.arc(p[0], p[1], 7 * px, 0, 2 * Math.PI);
      ctx.strokeStyle = COLOURS.target;
      ctx.lineWidth = 2 * px;
      ctx.stroke();
    }
    if (o.probe_px) {
      const p = o.probe_px;
      const tip = o.probe_tip_px;
      if (tip) {
        ctx.beginPath();
        ctx.moveTo(p[0], p[1]);
        ctx.lineTo(tip[0], tip[1]);
        ctx.strokeStyle = COLOURS.probe;
        ctx.lineWidth = 2.5 * px;
        ctx.stroke();
        const a = Math.atan2(tip[1] - p[1], tip[0] - p[0]);
        ctx.beginPath();
        ctx.moveTo(tip[0], tip[1]);
        ctx.lineTo(tip[0] - 8 * px * Math.cos(a - 0.45), tip[1] - 8 * px * Math.sin(a - 0.45));
        ctx.lineTo(tip[0] - 8 * px * Math.cos(a + 0.45), tip[1] - 8 * px * Math.sin(a + 0.45));
        ctx.closePath();
        ctx.fillStyle = COLOURS.probe;
        ctx.fill();
      }
      ctx.beginPath();
      ctx.arc(p[0], p[1], 5 * px, 0, 2 * Math.PI);
      ctx.strokeStyle = COLOURS.probe;
      ctx.lineWidth = 2 * px;
      ctx.stroke();
    }
  }
}

function polyline(ctx: CanvasRenderingContext2D, pts: number[][], colour: string, width: number, dash: number[] = []): void {
  if (pts.length < 2) return;
  ctx.beginPath();
  ctx.moveTo(pts[0][0], pts[0][1]);
  for (let i = 1; i < pts.length; i++) ctx.lineTo(pts[i][0], pts[i][1]);
  ctx.strokeStyle = colour;
  ctx.lineWidth = width;
  ctx.lineJoin = "round";
  ctx.lineCap = "round";
  ctx.setLineDash(dash);
  ctx.stroke();
  ctx.setLineDash([]);
}

function dot(ctx: CanvasRenderingContext2D, p: number[], r: number, colour: string): void {
  ctx.beginPath();
  ctx.arc(p[0], p[1], r, 0, 2 * Math.PI);
  ctx.fillStyle = colour;
  ctx.fill();
}
