// The live OCT views: the polar B-scan as it comes from the probe, the same B-scan resampled into
// the disk seen along the probe, and the along-path image the service builds from the tracking
// B-scans of the running scan.

import { api, FINAL_SCAN_STATES, RateMeter, type BScanHeader, type Mode, type Telemetry } from "./api";
import "./panels.css";

const BACKGROUND = "#14171c";
const TEXT = "#d8dde6";
const TWO_PI = 2 * Math.PI;
/** The largest drawing buffer side we accept [px] (a canvas without a CSS size would grow). */
const MAX_BUFFER_PX = 2048;
/** B-scans drawn per second at most (the OCT gives 50; docs/console.md has the cost). */
export const BSCAN_MAX_FPS = 25;
/** The shortest time between two B-scans drawn [ms]: well under the service's period, so that
 * jitter drops none, yet a burst draws only its newest. */
const MIN_GAP_MS = 1000 / BSCAN_MAX_FPS / 2;

/** Sets a canvas's drawing buffer to its CSS size × devicePixelRatio; true when it changed. */
function fitBuffer(canvas: HTMLCanvasElement): boolean {
  const dpr = window.devicePixelRatio || 1;
  const width_px = Math.min(MAX_BUFFER_PX, Math.round(canvas.clientWidth * dpr));
  const height_px = Math.min(MAX_BUFFER_PX, Math.round(canvas.clientHeight * dpr));
  if (width_px <= 0 || height_px <= 0) return false; // not laid out (hidden tab)
  if (canvas.width === width_px && canvas.height === height_px) return false;
  canvas.width = width_px;
  canvas.height = height_px;
  return true;
}

/** A tick step from 1-2-5 multiples so that ticks lie at least minGap apart. */
function niceStep(range: number, length_px: number, minGap_px: number): number {
  const raw = (range * minGap_px) / Math.max(1, length_px);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 2.5, 5, 10]) if (m * mag >= raw) return m * mag;
  return 10 * mag;
}

/** The geometry of one B-scan as drawn: image size and the radius of each row. */
interface Layout {
  cols: number;
  rows: number;
  start_mm: number;
  rowPitch_mm: number;
}

/** The B-scan header's layout, fitted to the decoded image's size (in case they differ). */
function layoutOf(header: BScanHeader, bitmap: ImageBitmap): Layout | null {
  const { a_lines, depth_samples, start_radius_mm, depth_pixel_mm } = header;
  if (!(a_lines > 0 && depth_samples > 0 && depth_pixel_mm > 0 && Number.isFinite(start_radius_mm))) return null;
  if (bitmap.width <= 0 || bitmap.height <= 0) return null;
  return {
    cols: bitmap.width,
    rows: bitmap.height,
    start_mm: Math.max(0, start_radius_mm),
    rowPitch_mm: (depth_pixel_mm * depth_samples) / bitmap.height,
  };
}

/** Live B-scans on two canvases: polar (A-lines across, depth down) and the cartesian disk. */
export class BScanView {
  private lastShown_ms = -Infinity;
  private readonly polarCtx: CanvasRenderingContext2D | null;
  private readonly cartCtx: CanvasRenderingContext2D | null;
  private readonly meter = new RateMeter();
  private decoding = false;
  private pending: { header: BScanHeader; image: Blob } | null = null;
  private pendingTimer: number | null = null;
  private bitmap: ImageBitmap | null = null;
  private layout: Layout | null = null;

  // Pixel readback of the decoded JPEG (reused while its size stays).
  private reader: OffscreenCanvas | HTMLCanvasElement | null = null;
  private readerCtx: OffscreenCanvasRenderingContext2D | CanvasRenderingContext2D | null = null;

  // Cartesian resampling: for each canvas pixel the byte offset of its polar sample, or
  // OUTSIDE / INSIDE_SHEATH; rebuilt only when the canvas size or the layout changes.
  private lut: Int32Array | null = null;
  private lutKey = "";
  private lutMmPerPx = 1;
  private out: ImageData | null = null;
  private out32: Uint32Array | null = null;
  private readonly grey = new Uint32Array(256);

  constructor(
    private readonly polar: HTMLCanvasElement,
    private readonly cartesian: HTMLCanvasElement,
  ) {
    this.polarCtx = polar.getContext("2d", { alpha: false });
    this.cartCtx = cartesian.getContext("2d", { alpha: false });
    for (let g = 0; g < 256; g++) this.grey[g] = (0xff000000 | (g << 16) | (g << 8) | g) >>> 0;
    const refit = () => {
      const a = fitBuffer(this.polar);
      const b = fitBuffer(this.cartesian);
      if (a || b) this.redraw();
    };
    if (typeof ResizeObserver !== "undefined") {
      const observer = new ResizeObserver(refit);
      observer.observe(polar);
      observer.observe(cartesian);
    }
    window.addEventListener("resize", refit); // also catches a devicePixelRatio change
    fitBuffer(polar);
    fitBuffer(cartesian);
    this.redraw();
  }

  /** Draw one B-scan from /ws/bscans (header + JPEG blob). While one decodes, the newest that
   * came meanwhile waits (older ones are dropped) and is drawn next: the service sends at most
   * BSCAN_MAX_FPS, and dropping a B-scan that came early by the clock (network jitter) cost a
   * third of them on a busy machine. */
  show(header: BScanHeader, image: Blob): void {
    // Nothing to draw on (hidden page, or both canvases out of the layout): save the decode.
    if (document.hidden || (this.polar.clientWidth === 0 && this.cartesian.clientWidth === 0)) return;
    // Bursts (a stalled socket delivering several at once) draw their newest only.
    const now_ms = performance.now();
    if (this.decoding || now_ms - this.lastShown_ms < MIN_GAP_MS) {
      this.pending = { header, image };
      if (!this.decoding && this.pendingTimer === null) {
        this.pendingTimer = window.setTimeout(() => this.takePending(), MIN_GAP_MS - (now_ms - this.lastShown_ms));
      }
      return;
    }
    this.lastShown_ms = now_ms;
    this.decoding = true;
    createImageBitmap(image)
      .then((bitmap) => {
        const layout = layoutOf(header, bitmap);
        if (!layout) {
          bitmap.close();
          return;
        }
        this.bitmap?.close();
        this.bitmap = bitmap;
        this.layout = layout;
        this.redraw();
        this.meter.tick();
      })
      .catch(() => {
        // An undecodable image: skip it, the next one comes in 20 ms.
      })
      .finally(() => {
        this.decoding = false;
        this.takePending();
      });
  }

  private takePending(): void {
    if (this.pendingTimer !== null) window.clearTimeout(this.pendingTimer);
    this.pendingTimer = null;
    const next = this.pending;
    this.pending = null;
    if (next) this.show(next.header, next.image);
  }

  /** B-scans drawn per second in the browser (RateMeter). */
  fps(): number {
    return this.meter.rate();
  }

  private redraw(): void {
    this.drawPolar();
    this.drawCartesian();
  }

  private drawPolar(): void {
    const ctx = this.polarCtx;
    if (!ctx) return;
    const W = this.polar.width;
    const H = this.polar.height;
    const dpr = window.devicePixelRatio || 1;
    ctx.fillStyle = BACKGROUND;
    ctx.fillRect(0, 0, W, H);
    const bitmap = this.bitmap;
    const layout = this.layout;
    if (!bitmap || !layout) {
      this.placeholder(ctx, W, H);
      return;
    }
    const font_px = Math.round(10 * dpr);
    const left = Math.round(36 * dpr); // tick labels and the rotated axis label apart
    const bottom = Math.round(24 * dpr);
    const top = Math.round(4 * dpr);
    const right = Math.round(6 * dpr);
    const pw = W - left - right;
    const ph = H - top - bottom;
    if (pw <= 4 || ph <= 4) return;
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(bitmap, 0, 0, layout.cols, layout.rows, left, top, pw, ph);

    ctx.font = `${font_px}px system-ui, sans-serif`;
    ctx.fillStyle = TEXT;
    ctx.strokeStyle = TEXT;
    ctx.lineWidth = Math.max(1, dpr);
    ctx.beginPath();
    // A-line axis: quarter turns.
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (let q = 0; q <= 4; q++) {
      const x = left + (pw * q) / 4;
      ctx.moveTo(x, top + ph);
      ctx.lineTo(x, top + ph + 3 * dpr);
      const j = Math.round((layout.cols * q) / 4);
      ctx.textAlign = q === 0 ? "left" : q === 4 ? "right" : "center";
      ctx.fillText(String(j), x, top + ph + 4 * dpr);
    }
    ctx.textAlign = "center";
    ctx.fillText("A-line", left + pw / 2, top + ph + 4 * dpr + font_px);
    // Depth axis: depth below the sheath's inner wall (row 0) [mm].
    const depth_mm = layout.rows * layout.rowPitch_mm;
    const step_mm = niceStep(depth_mm, ph, 22 * dpr);
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (let d_mm = 0; d_mm <= depth_mm + 1e-9; d_mm += step_mm) {
      const y = top + (d_mm / depth_mm) * ph;
      ctx.moveTo(left - 3 * dpr, y);
      ctx.lineTo(left, y);
      ctx.fillText(d_mm.toFixed(step_mm < 1 ? 1 : 0), left - 4 * dpr, Math.min(Math.max(y, top + font_px / 2), top + ph - font_px / 2));
    }
    ctx.stroke();
    ctx.save();
    ctx.translate(font_px * 0.6, top + ph / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.fillText("depth [mm]", 0, 0);
    ctx.restore();
  }

  private placeholder(ctx: CanvasRenderingContext2D, W: number, H: number): void {
    const dpr = window.devicePixelRatio || 1;
    ctx.fillStyle = "#8a8f98";
    ctx.font = `${Math.round(12 * dpr)}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText("waiting for B-scans", W / 2, H / 2);
  }

  /** The polar image's RGBA bytes, through a reused readback canvas. */
  private readPixels(bitmap: ImageBitmap): Uint8ClampedArray | null {
    const w = bitmap.width;
    const h = bitmap.height;
    if (!this.reader || this.reader.width !== w || this.reader.height !== h) {
      this.reader = typeof OffscreenCanvas !== "undefined" ? new OffscreenCanvas(w, h) : document.createElement("canvas");
      this.reader.width = w;
      this.reader.height = h;
      this.readerCtx = this.reader.getContext("2d", { willReadFrequently: true }) as
        | OffscreenCanvasRenderingContext2D
        | CanvasRenderingContext2D
        | null;
    }
    const ctx = this.readerCtx;
    if (!ctx) return null;
    ctx.drawImage(bitmap, 0, 0);
    return ctx.getImageData(0, 0, w, h).data;
  }

  /** Build the per-pixel lookup for the current canvas size and layout (once per change). */
  private ensureLut(W: number, H: number, L: Layout): void {
    const key = `${W}x${H}:${L.cols}x${L.rows}:${L.start_mm}:${L.rowPitch_mm}`;
    if (this.lut && this.lutKey === key) return;
    const n = W * H;
    const lut = new Int32Array(n);
    const outer_mm = L.start_mm + L.rows * L.rowPitch_mm;
    const mmPerPx = outer_mm / (Math.min(W, H) / 2);
    const cx = W / 2;
    const cy = H / 2;
    for (let y = 0, i = 0; y < H; y++) {
      const Y_mm = (y + 0.5 - cy) * mmPerPx;
      for (let x = 0; x < W; x++, i++) {
        const X_mm = (x + 0.5 - cx) * mmPerPx;
        const rho_mm = Math.hypot(X_mm, Y_mm);
        if (rho_mm >= outer_mm) {
          lut[i] = -1;
          continue;
        }
        if (rho_mm < L.start_mm) {
          lut[i] = -2;
          continue;
        }
        const row = Math.min(L.rows - 1, Math.floor((rho_mm - L.start_mm) / L.rowPitch_mm));
        // Screen y points down, so the angle grows clockwise on screen (as the service's own
        // polar_to_cartesian draws it).
        let phi_rad = Math.atan2(Y_mm, X_mm);
        if (phi_rad < 0) phi_rad += TWO_PI;
        const col = Math.round((phi_rad / TWO_PI) * L.cols) % L.cols;
        lut[i] = (row * L.cols + col) * 4;
      }
    }
    this.lut = lut;
    this.lutKey = key;
    this.lutMmPerPx = mmPerPx;
    if (this.cartCtx && (!this.out || this.out.width !== W || this.out.height !== H)) {
      this.out = this.cartCtx.createImageData(W, H);
      this.out32 = new Uint32Array(this.out.data.buffer);
    }
  }

  private drawCartesian(): void {
    const ctx = this.cartCtx;
    if (!ctx) return;
    const W = this.cartesian.width;
    const H = this.cartesian.height;
    const bitmap = this.bitmap;
    const layout = this.layout;
    if (!bitmap || !layout) {
      ctx.fillStyle = BACKGROUND;
      ctx.fillRect(0, 0, W, H);
      this.placeholder(ctx, W, H);
      return;
    }
    const src = this.readPixels(bitmap);
    if (!src) return;
    this.ensureLut(W, H, layout);
    const lut = this.lut;
    const out32 = this.out32;
    if (!lut || !out32 || !this.out) return;
    const grey = this.grey;
    const outside = 0xff1c1714; // BACKGROUND as little-endian ABGR
    const sheath = 0xff000000;
    for (let i = 0, n = lut.length; i < n; i++) {
      const s = lut[i];
      out32[i] = s >= 0 ? grey[src[s]] : s === -1 ? outside : sheath;
    }
    ctx.putImageData(this.out, 0, 0);
    this.drawScaleBar(ctx, W, H);
  }

  private drawScaleBar(ctx: CanvasRenderingContext2D, W: number, H: number): void {
    const dpr = window.devicePixelRatio || 1;
    const bar_px = 1 / this.lutMmPerPx; // 1 mm
    const x0 = Math.round(8 * dpr);
    const y0 = H - Math.round(10 * dpr);
    ctx.strokeStyle = TEXT;
    ctx.fillStyle = TEXT;
    ctx.lineWidth = Math.max(2, 2 * dpr);
    ctx.beginPath();
    ctx.moveTo(x0, y0);
    ctx.lineTo(x0 + bar_px, y0);
    ctx.moveTo(x0, y0 - 3 * dpr);
    ctx.lineTo(x0, y0 + 3 * dpr);
    ctx.moveTo(x0 + bar_px, y0 - 3 * dpr);
    ctx.lineTo(x0 + bar_px, y0 + 3 * dpr);
    ctx.stroke();
    ctx.font = `${Math.round(10 * dpr)}px system-ui, sans-serif`;
    ctx.textAlign = "left";
    ctx.textBaseline = "bottom";
    ctx.fillText("1 mm", x0, y0 - 4 * dpr);
    // The probe axis.
    const c = Math.round(3 * dpr);
    ctx.lineWidth = Math.max(1, dpr);
    ctx.beginPath();
    ctx.moveTo(W / 2 - c, H / 2);
    ctx.lineTo(W / 2 + c, H / 2);
    ctx.moveTo(W / 2, H / 2 - c);
    ctx.lineTo(W / 2, H / 2 + c);
    ctx.stroke();
  }
}

const POLL_MS = 1500;
const FINAL_MODES = new Set<Mode>([...FINAL_SCAN_STATES, "idle", "homing"]);

/** The along-path image's scale, from the response's x-* headers (routes/scans.py). */
interface AlongScale {
  s_start_mm: number;
  spacing_mm: number;
  depth_pixel_mm: number;
}

function scaleOf(headers: Headers): AlongScale | null {
  const get = (name: string) => Number.parseFloat(headers.get(name) ?? "");
  const scale = { s_start_mm: get("x-s-start-mm"), spacing_mm: get("x-spacing-mm"), depth_pixel_mm: get("x-depth-pixel-mm") };
  const ok = Number.isFinite(scale.s_start_mm) && scale.spacing_mm > 0 && scale.depth_pixel_mm > 0;
  return ok ? scale : null;
}

/** Tick values from lo to hi at a 1-2-5 step, at least minGap_px apart over span_px. */
function ticks(lo: number, hi: number, span_px: number, minGap_px: number): { values: number[]; step: number } {
  const step = niceStep(Math.max(hi - lo, 1e-9), span_px, minGap_px);
  const values: number[] = [];
  for (let v = Math.ceil(lo / step - 1e-9) * step; v <= hi + 1e-9; v += step) values.push(v);
  return { values, step };
}

function label(v: number, step: number): string {
  const digits = step >= 1 ? 0 : Math.min(3, Math.ceil(-Math.log10(step) - 1e-9));
  return v.toFixed(digits);
}

/** The along-path OCT image of the running (or last) scan on one canvas with its axes (arc
 * length along the path [mm], depth below the tissue surface [mm]), refreshed while it tracks;
 * the same drawing after the scan, from the report's flattened image. */
export class AlongPathView {
  private readonly canvas: HTMLCanvasElement;
  private readonly ctx: CanvasRenderingContext2D | null;
  private readonly caption: HTMLElement;
  private version = 0;
  private lastFetch_ms = -Infinity;
  private inFlight = false;
  /** The scan being watched (tracking or paused seen), until it ends. */
  private watching: string | null = null;
  /** A scan that ended while a request was in flight: fetch its final image next. */
  private pendingFinal: string | null = null;
  private shownId: string | null = null;
  private bitmap: ImageBitmap | null = null;
  private scale: AlongScale | null = null;

  constructor(private readonly root: HTMLElement) {
    this.root.classList.add("along-path");
    this.canvas = document.createElement("canvas");
    this.canvas.dataset.testid = "along-path-canvas";
    this.canvas.setAttribute("role", "img");
    this.canvas.setAttribute("aria-label", "along-path OCT image");
    this.ctx = this.canvas.getContext("2d", { alpha: false });
    this.caption = document.createElement("div");
    this.caption.className = "along-path-caption";
    this.caption.dataset.testid = "along-path-caption";
    this.caption.textContent = "no along-path image yet";
    this.root.append(this.canvas, this.caption);
    const refit = () => {
      if (fitBuffer(this.canvas)) this.draw();
    };
    if (typeof ResizeObserver !== "undefined") new ResizeObserver(refit).observe(this.canvas);
    window.addEventListener("resize", refit);
    fitBuffer(this.canvas);
    this.draw();
  }

  /** Called with every telemetry message; fetches the image at most once per 1.5 s while mode is "tracking" or "paused", and when the scan ends until its report gives the final image (every 1.5 s while the endpoint answers 204). Keeps showing the last image between scans; the caption says the scan id and the columns, or "no tracking B-scans yet" while the endpoint has none. */
  update(t: Telemetry): void {
    const id = t.scan_id;
    const scanning = t.mode === "tracking" || t.mode === "paused";
    if (this.watching && (id !== this.watching || FINAL_MODES.has(t.mode))) {
      // The watched scan ended (or another one started): its final image, once.
      this.pendingFinal = this.watching;
      this.watching = null;
    }
    if (scanning && id) this.watching = id;
    if (this.inFlight) return;
    const now_ms = performance.now();
    if (this.pendingFinal) {
      // Retried at the poll's pace while the report is being written (the endpoint's 204).
      if (now_ms - this.lastFetch_ms < POLL_MS) return;
      const final = this.pendingFinal;
      this.pendingFinal = null;
      this.fetchImage(final, true);
      return;
    }
    if (scanning && this.watching && !document.hidden && now_ms - this.lastFetch_ms >= POLL_MS) this.fetchImage(this.watching);
  }

  private fetchImage(id: string, final = false): void {
    this.inFlight = true;
    this.lastFetch_ms = performance.now();
    this.version += 1;
    // raw: the flattened image itself, after the scan too (not the report's figure).
    fetch(`${api.alongPathUrl(id, this.version)}&raw=true`, { cache: "no-store" })
      .then(async (response) => {
        if (response.status === 204 && final && this.watching === null) {
          // The scan has ended and its report is not written yet: ask again on a later message.
          this.pendingFinal = id;
          if (this.shownId !== id) this.setCaption(`scan ${id}: the along-path image is being written`);
          return;
        }
        if (response.status === 404 || response.status === 409 || response.status === 204) {
          this.setCaption(`scan ${id}: no tracking B-scans yet`);
          return;
        }
        if (!response.ok) {
          this.setCaption(`scan ${id}: along-path image unavailable (${response.status})`);
          return;
        }
        const scale = scaleOf(response.headers);
        if (!scale) {
          this.setCaption(`scan ${id}: along-path image without its scale`);
          return;
        }
        // Decoded aside first (off the main thread), so that a bad image leaves the last one.
        let bitmap: ImageBitmap;
        try {
          bitmap = await createImageBitmap(await response.blob());
        } catch {
          this.setCaption(`scan ${id}: undecodable along-path image`);
          return;
        }
        this.bitmap?.close();
        this.bitmap = bitmap;
        this.scale = scale;
        this.shownId = id;
        const length_mm = bitmap.width * scale.spacing_mm;
        const depth_mm = bitmap.height * scale.depth_pixel_mm;
        this.canvas.dataset.scan = id;
        this.canvas.dataset.columns = String(bitmap.width);
        this.caption.textContent = `scan ${id}: ${bitmap.width} columns, ${length_mm.toFixed(1)} mm along the path, ${depth_mm.toFixed(2)} mm deep`;
        this.draw();
        if (final) this.canvas.dataset.final = id; // the scan's last image (the tests wait on it)
      })
      .catch(() => {
        this.setCaption(`scan ${id}: service unreachable`);
      })
      .finally(() => {
        this.inFlight = false;
      });
  }

  /** The image stretched into the plot area, with ticks and labels on both axes. */
  private draw(): void {
    const ctx = this.ctx;
    if (!ctx) return;
    const W = this.canvas.width;
    const H = this.canvas.height;
    if (W <= 0 || H <= 0) return;
    const dpr = window.devicePixelRatio || 1;
    ctx.fillStyle = BACKGROUND;
    ctx.fillRect(0, 0, W, H);
    const bitmap = this.bitmap;
    const scale = this.scale;
    if (!bitmap || !scale) {
      ctx.fillStyle = "#8a8f98";
      ctx.font = `${Math.round(12 * dpr)}px system-ui, sans-serif`;
      ctx.textAlign = "center";
      ctx.textBaseline = "middle";
      ctx.fillText("no along-path image yet", W / 2, H / 2);
      this.canvas.dataset.xTicks = "0";
      this.canvas.dataset.yTicks = "0";
      return;
    }
    const font_px = Math.round(11 * dpr);
    const left = Math.round(44 * dpr);
    const right = Math.round(10 * dpr);
    const top = Math.round(6 * dpr);
    const bottom = Math.round(32 * dpr);
    const pw = W - left - right;
    const ph = H - top - bottom;
    if (pw <= 4 || ph <= 4) return;
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(bitmap, left, top, pw, ph);

    const s0_mm = scale.s_start_mm;
    const s1_mm = s0_mm + bitmap.width * scale.spacing_mm;
    const depth_mm = bitmap.height * scale.depth_pixel_mm;
    ctx.font = `${font_px}px system-ui, sans-serif`;
    ctx.fillStyle = TEXT;
    ctx.strokeStyle = TEXT;
    ctx.lineWidth = Math.max(1, dpr);
    ctx.beginPath();
    ctx.rect(left - 0.5, top - 0.5, pw + 1, ph + 1);
    // x: arc length along the path [mm].
    const xt = ticks(s0_mm, s1_mm, pw, 56 * dpr);
    ctx.textBaseline = "top";
    for (const s_mm of xt.values) {
      const x = left + ((s_mm - s0_mm) / (s1_mm - s0_mm || 1)) * pw;
      ctx.moveTo(x, top + ph);
      ctx.lineTo(x, top + ph + 4 * dpr);
      ctx.textAlign = "center";
      ctx.fillText(label(s_mm, xt.step), Math.min(Math.max(x, left + font_px), W - font_px), top + ph + 5 * dpr);
    }
    ctx.textAlign = "center";
    ctx.fillText("along the path [mm]", left + pw / 2, top + ph + 6 * dpr + font_px);
    // y: depth below the tissue surface [mm] (row 0: the surface).
    const yt = ticks(0, depth_mm, ph, 20 * dpr);
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const d_mm of yt.values) {
      const y = top + (d_mm / depth_mm) * ph;
      ctx.moveTo(left - 4 * dpr, y);
      ctx.lineTo(left, y);
      ctx.fillText(label(d_mm, yt.step), left - 5 * dpr, Math.min(Math.max(y, top + font_px / 2), top + ph - font_px / 2));
    }
    ctx.stroke();
    ctx.save();
    ctx.translate(font_px * 0.7, top + ph / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText("depth [mm]", 0, 0);
    ctx.restore();
    this.canvas.dataset.xTicks = String(xt.values.length);
    this.canvas.dataset.yTicks = String(yt.values.length);
  }

  /** A message about `id`, saying which scan's image stays on screen if it is another one. */
  private setCaption(text: string): void {
    const shown = this.shownId && !text.startsWith(`scan ${this.shownId}:`) ? ` (showing scan ${this.shownId})` : "";
    this.caption.textContent = text + shown;
  }
}
