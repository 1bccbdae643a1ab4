// The drawn scan path and the visibility rectangle, in pixels of the endoscope frame, with undo.
// Pure state: no DOM. The endoscope view turns pointer events into these calls.

export type Point = [number, number];
export type Rect = [number, number, number, number]; // u_min, v_min, u_max, v_max [px]

export type Tool = "points" | "freehand" | "edit" | "rect";

interface Snapshot {
  points: Point[];
  rect: Rect;
}

/** Freehand strokes keep a point when the pointer moved this far from the last one [px]. */
export const FREEHAND_STEP_PX = 4;
/** Freehand strokes are simplified to within this distance of the stroke [px] (Douglas–Peucker). */
export const SIMPLIFY_TOL_PX = 1.5;
/** A vertex is picked when the pointer is this close [px]. */
export const PICK_RADIUS_PX = 8;

export class PathEditor {
  points: Point[] = [];
  rect: Rect;
  private undoStack: Snapshot[] = [];
  private stroke: Point[] | null = null;
  private dragging = -1;
  private rectStart: Point | null = null;
  /** Called after every change (the console re-checks the path). */
  onChange: () => void = () => {};

  constructor(
    public width_px: number,
    public height_px: number,
    rect: Rect,
  ) {
    this.rect = [...rect] as Rect;
  }

  get canUndo(): boolean {
    return this.undoStack.length > 0;
  }

  private save(): void {
    this.undoStack.push({ points: this.points.map((p) => [...p] as Point), rect: [...this.rect] as Rect });
    if (this.undoStack.length > 200) this.undoStack.shift();
  }

  private changed(): void {
    this.onChange();
  }

  private clamp(p: Point): Point {
    return [Math.min(Math.max(p[0], 0), this.width_px - 1), Math.min(Math.max(p[1], 0), this.height_px - 1)];
  }

  /** Index of the vertex within PICK_RADIUS_PX of p, or -1. */
  pick(p: Point, radius_px = PICK_RADIUS_PX): number {
    let best = -1;
    let bestD = radius_px;
    this.points.forEach((q, i) => {
      const d = Math.hypot(q[0] - p[0], q[1] - p[1]);
      if (d <= bestD) {
        bestD = d;
        best = i;
      }
    });
    return best;
  }

  addPoint(p: Point): void {
    const c = this.clamp(p);
    const last = this.points[this.points.length - 1];
    if (last && Math.hypot(last[0] - c[0], last[1] - c[1]) < 1) return; // a double click
    this.save();
    this.points.push(c);
    this.changed();
  }

  deletePoint(i: number): void {
    if (i < 0 || i >= this.points.length) return;
    this.save();
    this.points.splice(i, 1);
    this.changed();
  }

  /** Insert p into the segment nearest to it (edit tool: click on the path). */
  insertPoint(p: Point): void {
    if (this.points.length < 2) return this.addPoint(p);
    let best = 0;
    let bestD = Infinity;
    for (let i = 0; i + 1 < this.points.length; i++) {
      const d = distanceToSegment(p, this.points[i], this.points[i + 1]);
      if (d < bestD) {
        bestD = d;
        best = i;
      }
    }
    this.save();
    this.points.splice(best + 1, 0, this.clamp(p));
    this.changed();
  }

  beginStroke(p: Point): void {
    this.save();
    this.stroke = [this.clamp(p)];
    this.points.push(this.stroke[0]);
  }

  extendStroke(p: Point): void {
    if (!this.stroke) return;
    const c = this.clamp(p);
    const last = this.stroke[this.stroke.length - 1];
    if (Math.hypot(c[0] - last[0], c[1] - last[1]) < FREEHAND_STEP_PX) return;
    this.stroke.push(c);
    this.points.push(c);
  }

  endStroke(): void {
    if (!this.stroke) return;
    const n = this.stroke.length;
    const simplified = simplify(this.stroke, SIMPLIFY_TOL_PX);
    this.points.splice(this.points.length - n, n, ...simplified);
    this.stroke = null;
    this.changed();
  }

  get stroking(): boolean {
    return this.stroke !== null;
  }

  beginDrag(i: number): void {
    this.save();
    this.dragging = i;
  }

  drag(p: Point): void {
    if (this.dragging < 0) return;
    this.points[this.dragging] = this.clamp(p);
  }

  endDrag(): void {
    if (this.dragging < 0) return;
    this.dragging = -1;
    this.changed();
  }

  get draggingIndex(): number {
    return this.dragging;
  }

  beginRect(p: Point): void {
    this.save();
    this.rectStart = this.clamp(p);
  }

  dragRect(p: Point): void {
    if (!this.rectStart) return;
    const c = this.clamp(p);
    const s = this.rectStart;
    this.rect = [Math.min(s[0], c[0]), Math.min(s[1], c[1]), Math.max(s[0], c[0]), Math.max(s[1], c[1])];
  }

  endRect(): void {
    if (!this.rectStart) return;
    this.rectStart = null;
    const [u0, v0, u1, v1] = this.rect;
    if (u1 - u0 < 20 || v1 - v0 < 20) {
      // Too small to mean anything: a click, not a rectangle.
      this.undo();
      return;
    }
    this.changed();
  }

  undo(): void {
    const s = this.undoStack.pop();
    if (!s) return;
    this.points = s.points;
    this.rect = s.rect;
    this.stroke = null;
    this.dragging = -1;
    this.rectStart = null;
    this.changed();
  }

  clear(): void {
    if (this.points.length === 0) return;
    this.save();
    this.points = [];
    this.changed();
  }

  /** Replace the path (a path set through the API, shown in the console). */
  load(points: Point[], rect?: Rect): void {
    this.save();
    this.points = points.map((p) => this.clamp(p));
    if (rect) this.rect = [...rect] as Rect;
    this.changed();
  }

  /**
   * Empty the drawing without a change event or undo: the drawn pixels became the path on the
   * tissue (the service has it) and are stale once the camera moves.
   */
  reset(): void {
    this.points = [];
    this.undoStack = [];
    this.stroke = null;
    this.dragging = -1;
  }

  /** Length of the drawn polyline [px]. */
  length_px(): number {
    let total = 0;
    for (let i = 0; i + 1 < this.points.length; i++) {
      total += Math.hypot(this.points[i + 1][0] - this.points[i][0], this.points[i + 1][1] - this.points[i][1]);
    }
    return total;
  }
}

/** Indices of the points outside the visibility rectangle. */
export function outsideRect(points: Point[], rect: Rect): number[] {
  const [u0, v0, u1, v1] = rect;
  const out: number[] = [];
  points.forEach((p, i) => {
    if (p[0] < u0 || p[0] > u1 || p[1] < v0 || p[1] > v1) out.push(i);
  });
  return out;
}

export function distanceToSegment(p: Point, a: Point, b: Point): number {
  const dx = b[0] - a[0];
  const dy = b[1] - a[1];
  const len2 = dx * dx + dy * dy;
  const t = len2 === 0 ? 0 : Math.max(0, Math.min(1, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2));
  return Math.hypot(p[0] - (a[0] + t * dx), p[1] - (a[1] + t * dy));
}

/** Douglas–Peucker: the fewest points of `points` within `tol_px` of the original polyline. */
export function simplify(points: Point[], tol_px: number): Point[] {
  if (points.length <= 2) return points.slice();
  const keep = new Uint8Array(points.length);
  keep[0] = 1;
  keep[points.length - 1] = 1;
  const stack: [number, number][] = [[0, points.length - 1]];
  while (stack.length) {
    const [i, j] = stack.pop()!;
    let worst = -1;
    let worstD = tol_px;
    for (let k = i + 1; k < j; k++) {
      const d = distanceToSegment(points[k], points[i], points[j]);
      if (d > worstD) {
        worstD = d;
        worst = k;
      }
    }
    if (worst >= 0) {
      keep[worst] = 1;
      stack.push([i, worst], [worst, j]);
    }
  }
  return points.filter((_, k) => keep[k]);
}
