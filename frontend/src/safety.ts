// The E-stop as the console shows it, and what Start waits for.
//
// The click shows the E-stop engaged in the same task (the button, the mode badge, the frozen
// progress): nothing waits for the service's answer or the next telemetry message to say so.
// The POST's answer confirms it (or says it failed), then the bridge's status (the telemetry's
// estop_engaged) keeps it until the reset. Timings of the last press are kept for the tests
// and the benchmark (window.__octscanEstop).

import "./safety.css";
import { FINAL_SCAN_STATES, latchedCodes, postEstop, SCAN_STATES, type Telemetry } from "./api";

/** What the console knows of the E-stop. */
export type EStopPhase = "released" | "engaged" | "resetting";

/** The last press's times: performance.now() [ms] in this page, and the wall clock [ms]. */
export interface EStopTimes {
  clicked_ms: number;
  clicked_epoch_ms: number;
  /** The DOM says engaged (same task as the click). */
  shown_ms: number | null;
  /** The next animation frame after it: painted. */
  painted_ms: number | null;
  /** POST /api/estop answered (engaged at the service). */
  answered_ms: number | null;
  /** The telemetry (the bridge's status, through the controller) says engaged. */
  telemetry_ms: number | null;
  failed: string | null;
}

/** Telemetry's first "engaged" on this page (another console's press included), wall clock. */
export interface EStopSeen {
  telemetry_epoch_ms: number | null;
}

const ENDED = new Set<string>(FINAL_SCAN_STATES);
const RUNNING = new Set<string>(SCAN_STATES.filter((s) => !ENDED.has(s)));

export class EStop {
  phase: EStopPhase = "released";
  /** The service answered the last press. */
  confirmed = false;
  times: EStopTimes | null = null;
  readonly seen: EStopSeen = { telemetry_epoch_ms: null };
  private lastTelemetryEngaged = false;
  private resetAnswered = false;

  constructor(
    private button: HTMLButtonElement,
    private render: () => void,
    private fail: (message: string) => void,
  ) {
    const w = window as unknown as { __octscanEstop: unknown; __octscanEstopSeen: unknown };
    w.__octscanEstopSeen = this.seen;
    // pointerdown, not click: the stop goes out on the press, a click's release later.
    button.addEventListener("pointerdown", (e) => {
      if (e.button === 0) this.press();
    });
    button.addEventListener("click", (e) => {
      // A keyboard press (Enter/Space) or a synthetic click; a pointer press already sent it.
      if (this.times && performance.now() - this.times.clicked_ms < 1000 && e.detail > 0) return;
      this.press();
    });
    this.paint();
  }

  get engaged(): boolean {
    return this.phase !== "released";
  }

  press(): void {
    const t0 = performance.now();
    const times: EStopTimes = {
      clicked_ms: t0,
      clicked_epoch_ms: Date.now(),
      shown_ms: null,
      painted_ms: null,
      answered_ms: null,
      telemetry_ms: null,
      failed: null,
    };
    this.times = times;
    (window as unknown as { __octscanEstop: EStopTimes }).__octscanEstop = times;
    this.phase = "engaged";
    this.confirmed = false;
    postEstop()
      .then((answer) => {
        times.answered_ms = performance.now();
        this.confirmed = answer.estop_engaged;
        this.paint();
      })
      .catch((e: unknown) => {
        times.failed = e instanceof Error ? e.message : String(e);
        this.fail(times.failed);
        this.paint();
      });
    this.paint();
    this.render();
    times.shown_ms = performance.now();
    requestAnimationFrame(() => (times.painted_ms = performance.now()));
  }

  /** The reset was asked for: engaged until the telemetry says released. */
  resetting(): void {
    if (this.phase === "engaged") this.phase = "resetting";
    this.resetAnswered = false;
    this.paint();
  }

  /** The reset's answer: released once the telemetry says so too. */
  resetAnsweredOk(): void {
    this.resetAnswered = true;
  }

  /** The reset failed: still engaged. */
  resetFailed(): void {
    if (this.phase === "resetting") this.phase = "engaged";
    this.paint();
  }

  /** Each telemetry message: the bridge's status as the controller sees it. */
  fromTelemetry(t: Telemetry): void {
    const engaged = Boolean(t.estop_engaged);
    const was = this.lastTelemetryEngaged;
    if (engaged && !was) {
      this.seen.telemetry_epoch_ms = Date.now();
      if (this.times && this.times.telemetry_ms === null) this.times.telemetry_ms = performance.now();
    }
    this.lastTelemetryEngaged = engaged;
    if (engaged) {
      if (this.phase === "released") this.phase = "engaged";
      this.confirmed = true;
    } else if (was || (this.phase === "resetting" && this.resetAnswered)) {
      // Released at the service: after our reset, or another console's. (A press the
      // telemetry has not shown yet stays engaged: it lags the click.)
      this.phase = "released";
      this.confirmed = false;
    }
    this.paint();
  }

  private paint(): void {
    const b = this.button;
    const phase = this.phase;
    b.dataset.engaged = String(phase !== "released");
    b.dataset.phase = phase;
    b.dataset.confirmed = String(this.confirmed);
    b.textContent = phase === "released" ? "E-STOP" : phase === "resetting" ? "RESETTING" : "E-STOPPED";
    b.title =
      phase === "released"
        ? "Stop the robot now (latched until reset)"
        : this.times?.failed
          ? `the E-stop request failed (${this.times.failed}): use the robot's own stop`
          : this.confirmed
            ? "E-stop engaged: the robot holds until Reset E-stop"
            : "E-stop sent: waiting for the service's answer";
    document.body.dataset.estop = String(phase !== "released");
  }
}

/** What the mode badge says: the E-stop and a latched fault first, a running scan's mode next. */
export function shownMode(t: Telemetry | null, estop: EStop): string {
  if (estop.engaged) return "fault";
  if (!t) return "idle";
  if (latchedCodes(t.fault_latched).length) return "fault";
  let mode: string = t.mode;
  // A past scan's end, until nothing blocks the next one: a fault ended by an E-stop that is
  // now reset shows idle (the progress text keeps "last scan: fault").
  if (mode === "idle" && t.scan_state && ENDED.has(t.scan_state) && t.scan_state !== "fault") mode = t.scan_state;
  return mode;
}

export function isRunning(mode: string | undefined): boolean {
  return mode !== undefined && RUNNING.has(mode);
}

/** Start's gate: null when it may start, else why not (shown beside it). */
export function startBlocked(
  t: Telemetry | null,
  estop: EStop,
  operator: boolean,
  path: string | null,
): string | null {
  if (!operator) return "a viewer cannot start a scan";
  if (estop.engaged) return estop.phase === "resetting" ? "the E-stop is being reset" : "the E-stop is engaged: Reset E-stop";
  if (!t) return "no telemetry from the service yet";
  if (!t.bridge_alive) return "the robot bridge is not connected";
  if (t.estop_engaged) return "the E-stop is engaged: Reset E-stop";
  const latched = latchedCodes(t.fault_latched);
  if (latched.length) return `fault latched (${latched.join(", ")}): Acknowledge it`;
  if (t.mode !== "idle") return t.mode === "homing" ? "the robot is going home" : `a scan is ${t.mode}`;
  if (t.scan_state && !ENDED.has(t.scan_state)) return `the last scan is still ${t.scan_state}`;
  return path;
}
