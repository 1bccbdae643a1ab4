// The scan path from the drawing to the tissue, and its check.
//
// Each check sets the drawn path at the service (POST /api/path): the service resamples it
// along the tissue in F_c0, as the scan uses it. From the first Start on the drawing is gone
// (its pixels go stale when the camera moves) and the path lives on the tissue: the overlay
// draws it where it lies in each frame, every later Start (after an E-stop, a stall, a reload)
// scans that same path, and its check runs again from wherever the robot is. "Draw again" is
// the one way to a new drawing.

import {
  api,
  ApiError,
  checkSetPath,
  getTissuePath,
  setTissuePath,
  type PathCheck,
  type TissuePath,
} from "./api";
import { checkSummary, partialQuestion, percent, renderSummary, segmentOfPoints } from "./check_labels";
import type { EndoscopeView } from "./endoscope";
import { outsideRect, type PathEditor, type Point } from "./path_editor";

const CHECK_DEBOUNCE_MS = 400;
/** After a 429 (a check of the same user running), the wait before asking again. */
const CHECK_RETRY_MS = 500;

export interface PathFlowDeps {
  editor: PathEditor;
  view: EndoscopeView;
  summary: HTMLElement;
  viewer: boolean;
  /** Take the control lease when free; an error's text when it cannot be had. */
  control: () => Promise<string | null>;
  update: () => void;
}

function errorText(e: unknown): string {
  if (e instanceof ApiError) return `${e.status}: ${e.message}`;
  if (e instanceof Error) return e.message;
  return String(e);
}

export class PathFlow {
  /** Edits of the drawing. */
  private version = 0;
  /** Checks of the path on the tissue asked for (one per return to idle). */
  private rechecks = 0;
  private timer = 0;
  private checking = false;
  private again = false;
  /** The path set at the service as this console knows it, and what it was set from. */
  tissue: TissuePath | null = null;
  private setFrom: number | null = null;
  /** True once the drawing became the path on the tissue (no drawing until Draw again). */
  committed = false;
  /** The last check's verdict, for the path set (committed) or the drawing `checkedFor`. */
  check: PathCheck | null = null;
  private checkedFor: number | "tissue" | null = null;
  /** The check the operator agreed to scan partly (the confirm asks once per check). */
  private confirmed: PathCheck | null = null;

  constructor(private d: PathFlowDeps) {
    d.editor.onChange = () => this.edited();
    // Drawing on the image while the path on the tissue is shown is the operator's own choice
    // of a new one, as "Draw again" is: the new drawing replaces it at its first check.
    d.view.onDrawAgain = () => this.drawAgain();
  }

  /** The page opened: a path already set (`path_set` in the status) lives on the tissue. */
  async load(pathSet: boolean): Promise<void> {
    if (!pathSet) return;
    const tissue = await getTissuePath().catch(() => null);
    if (tissue && this.d.editor.points.length === 0) {
      this.tissue = tissue;
      this.commit();
      this.recheck();
    }
  }

  private edited(): void {
    this.version += 1;
    this.check = null;
    this.checkedFor = null;
    this.d.view.setCheck(null);
    this.d.view.segmentOf = null;
    this.d.view.invalidate();
    // The verdict shown is the old path's until the new one's comes: never left on screen.
    renderSummary(this.d.summary, "checking", "checking the path…");
    window.clearTimeout(this.timer);
    this.timer = window.setTimeout(() => void this.run(), CHECK_DEBOUNCE_MS);
    this.d.update();
  }

  /** Check again from here: the set path after the robot moved (a scan, an E-stop, Home). */
  recheck(): void {
    if (!this.committed) return;
    this.rechecks += 1; // an answer for an earlier pose is dropped
    this.check = null;
    this.checkedFor = null;
    this.d.view.setCheck(null);
    renderSummary(this.d.summary, "checking", "checking the path on the tissue from here…");
    void this.run();
    this.d.update();
  }

  // One check in flight at a time (the service refuses a second one of the same token, 429):
  // a path changed meanwhile is checked when the answer comes.
  private async run(): Promise<void> {
    if (this.checking) {
      this.again = true;
      return;
    }
    this.checking = true;
    try {
      await this.once();
    } finally {
      this.checking = false;
      if (this.again) {
        this.again = false;
        void this.run();
      }
      this.d.update();
    }
  }

  private async once(): Promise<void> {
    const { editor, view, summary } = this.d;
    if (this.d.viewer) {
      renderSummary(summary, "none", "logged in as a viewer: an operator draws and checks paths");
      return;
    }
    const version = this.version;
    const rechecks = this.rechecks;
    const drawing = !this.committed;
    if (drawing && editor.points.length < 2) {
      view.setCheck(null);
      renderSummary(summary, "none", editor.points.length === 0 ? "Draw the scan path on the image." : "Add a second point.");
      return;
    }
    if (!drawing && !this.tissue) return;
    const refused = await this.d.control();
    if (refused !== null) {
      if (version !== this.version) return;
      view.setCheck(null);
      renderSummary(summary, refused.startsWith("control is held") ? "none" : "error", refused);
      return;
    }
    renderSummary(summary, "checking", drawing ? "checking the path…" : "checking the path on the tissue from here…");
    try {
      let result: PathCheck;
      if (drawing) {
        const body = { image_points: editor.points.map((p) => [...p]), visibility_rect_px: [...editor.rect] };
        // Set first (the service puts the drawing on the tissue, F_c0), then check the same
        // pixels from the same configuration: the path checked is the path set.
        this.tissue = await setTissuePath(body);
        this.setFrom = version;
        if (version !== this.version) return;
        result = await api.checkPath(body);
      } else {
        result = await checkSetPath();
      }
      // Changed meanwhile: another drawing, Start, or the robot moved since (a newer recheck).
      if (version !== this.version || drawing === this.committed || rechecks !== this.rechecks) return;
      this.check = result;
      this.checkedFor = drawing ? version : "tissue";
      if (drawing) view.segmentOf = segmentOfPoints(result.points_px, editor.points as Point[]);
      view.setCheck(result);
      this.showVerdict();
    } catch (e) {
      if (version !== this.version) return;
      if (e instanceof ApiError && e.status === 429) {
        // A check of the same user is running (another tab, or a page closed mid-check): this
        // one is asked again once that has had time to end, not shown as a refusal.
        renderSummary(summary, "checking", "another check of yours is running; checking again shortly…");
        await new Promise((resolve) => window.setTimeout(resolve, CHECK_RETRY_MS));
        if (version === this.version) this.again = true;
        return;
      }
      view.setCheck(null);
      renderSummary(summary, "error", `path refused: ${errorText(e)}`);
    }
  }

  private showVerdict(): void {
    const check = this.check;
    if (!check) return;
    const outside = this.committed ? 0 : outsideRect(this.d.editor.points, this.d.editor.rect).length;
    const { state, line, details } = checkSummary(check, outside);
    const where = this.committed ? "path on the tissue: " : "";
    renderSummary(this.d.summary, state, where + line, details);
  }

  /** A check is in flight (the browser tests wait for it to end before closing a page). */
  get checkInFlight(): boolean {
    return this.checking;
  }

  /** Why Start cannot scan this path, or null. */
  blocked(): string | null {
    if (this.checking && !this.check) return "the path is being checked";
    if (!this.committed && this.d.editor.points.length < 2) return "draw a path (two points at least)";
    if (this.committed && !this.tissue) return "no path set: Draw again";
    const current = this.committed ? this.checkedFor === "tissue" : this.checkedFor === this.version;
    if (!this.check || !current) return "the path is being checked";
    if (!this.committed && this.setFrom !== this.version) return "the path is being set";
    if (this.check.reachable_fraction <= 0) return "no point of the path is reachable (0 %): draw another";
    return null;
  }

  /** The confirm's question when the path is partly reachable and not yet agreed to, else null. */
  question(): string | null {
    const check = this.check;
    if (!check || check.reachable_fraction >= 1 || this.confirmed === check) return null;
    if (percent(check) >= 100 && !check.stretches.some((s) => !s.reachable)) return null;
    return partialQuestion(check);
  }

  agreed(): void {
    this.confirmed = this.check;
  }

  /** Start was accepted: the drawing is now the path on the tissue. */
  commit(): void {
    this.committed = true;
    this.d.editor.reset();
    this.d.view.locked = true;
    this.d.view.invalidate();
    if (this.check) this.showVerdict();
    this.d.update();
  }

  /** The operator's "Draw again": a new drawing replaces the path at its first check. */
  drawAgain(): void {
    this.committed = false;
    this.check = null;
    this.checkedFor = null;
    this.confirmed = null;
    this.d.view.locked = false;
    this.d.view.segmentOf = null;
    this.d.view.setCheck(null);
    this.d.editor.reset();
    this.version += 1;
    renderSummary(this.d.summary, "none", "Draw the scan path on the image (the path set stays until a new one is checked).");
    this.d.update();
  }
}
