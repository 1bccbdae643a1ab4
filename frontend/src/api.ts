// The service's REST API and streams, typed (see docs/service.md). All I/O of the console goes
// through this file.

/** idle, homing (POST /api/home moving), or a scan's state; done, aborted, fault and stalled are final. */
export type Mode =
  | "idle"
  | "homing"
  | "starting"
  | "positioning"
  | "tracking"
  | "paused"
  | "done"
  | "aborted"
  | "fault"
  | "stalled";

/** A scan's final states (stalled: the path not done, the robot fine; Home is the way back). */
export const FINAL_SCAN_STATES: readonly string[] = ["done", "aborted", "fault", "stalled"];

/** The last motion home (GET /api/home): lift off the tissue along m, then to q_initial. */
export interface HomeStatus {
  /** starting, lifting, returning, settling (moving); done or stopped at the end. */
  state: string;
  reason: string;
  started_at_s: number;
  ended_at_s: number | null;
  steps: number;
  steps_left: number | null;
  q_start: number[] | null;
  q_target: number[] | null;
  q_error: number[] | null;
}

/** Contact state of Section IV-D: 1 no object, 2 near, 3 contact. */
export type ContactState = 1 | 2 | 3;

export const CONTACT_NAMES: Record<number, string> = { 1: "no object", 2: "near", 3: "contact" };

/** One message of /ws/telemetry: one control step (or one idle/paused period). */
export interface Telemetry {
  time_s: number;
  scan_id: string | null;
  mode: Mode;
  bridge_alive: boolean;
  loop_hz: number;
  q: number[] | null;
  /** Present while a scan runs. */
  k?: number;
  path_points?: number;
  step?: number;
  contact_state?: ContactState;
  eta_mm?: number;
  orientation_err?: number | null;
  image_err_px?: number | null;
  depth_err_mm?: number | null;
  err3d_mm?: number | null;
  solve_ms?: number | null;
  step_ms?: number | null;
  qp_status?: string;
  active_constraints?: string[];
  /** e_o,t and e_i,t of Algorithm 1. */
  thresholds?: { orientation: number; image_px: number };
  /** Plain words: why the probe does not move now; null while it moves. */
  why_still?: string | null;
  /** The last scan's state and reason (idle: how the last scan ended). */
  scan_state?: string | null;
  scan_reason?: string | null;
  /** Latched faults to acknowledge before the next scan (null: none). */
  fault_latched?: FaultLatched | null;
  /** The newest B-scan's penetration estimate from its contact arc [mm]. */
  penetration_mm?: number | null;
  /** Idle: the last motion home (null before the first). */
  home?: HomeStatus | null;
  [key: string]: unknown;
}

/** The overlay carried by each /ws/frames header. */
export interface Overlay {
  path_px: number[][];
  k: number | null;
  probe_px: number[] | null;
  probe_n?: number[] | null;
  /** Where the probe's direction points, 2 mm from the lens, in the image [px]. */
  probe_tip_px?: number[] | null;
  covered: boolean[] | null;
}

export interface FrameHeader {
  seq: number;
  stamp_ns: number;
  width_px: number;
  height_px: number;
  overlay: Overlay | null;
}

export interface BScanHeader {
  seq: number;
  stamp_ns: number;
  a_lines: number;
  depth_samples: number;
  start_radius_mm: number;
  depth_pixel_mm: number;
}

export interface ScanSummary {
  id: string;
  state: string;
  reason: string;
  started_at_s: number;
  ended_at_s: number | null;
  path_points: number;
  steps: number;
  k: number;
  /** pending (an ended scan's report being written), written, failed, none. */
  report: "pending" | "written" | "failed" | "skipped" | "none";
}

export interface BridgeInfo {
  robot: string;
  alive: boolean;
  since_s: number;
  heartbeat_age_s: number | null;
  state: number | null;
  active_faults: string[];
  time_mode: string | null;
  /** The service's heartbeat watchdog: silence now, losses declared, longest silence alive. */
  heartbeat_silence_s?: number | null;
  losses?: number;
  max_silence_s?: number;
}

export interface ServiceEvent {
  /** Increasing number of the event in this run of the service. */
  n: number;
  time_s: number;
  kind: string;
  text: string;
}

/** What an operator must acknowledge before the next scan (POST /api/fault/ack). */
export interface FaultLatched {
  service: { code: string; reason: string; scan_id?: string; time_s?: number } | null;
  bridge: string[];
}

export function latchedCodes(f: FaultLatched | null | undefined): string[] {
  if (!f) return [];
  return [...(f.service ? [f.service.code] : []), ...f.bridge];
}

export interface ServiceStatus {
  api_version: string;
  perception_mode: string;
  bridge: BridgeInfo;
  scan: ScanSummary | null;
  path_set: boolean;
  loop_hz: number;
  telemetry: Telemetry | null;
  events: ServiceEvent[];
  estop_engaged: boolean;
  fault_latched: FaultLatched | null;
  camera_rate_hz: number;
  oct_rate_hz: number;
  frame_size_px: [number, number];
  default_visibility_rect_px: number[];
}

export interface StreamInfo {
  key: string;
  received: number;
  rejected_malformed: number;
  rejected_version: number;
  rate_hz: number;
  age_s: number | null;
  last_seq: number;
}

/** Desired points first..last (inclusive) with one verdict (octscan.service.path_check). */
export interface PathCheckStretch {
  first: number;
  last: number;
  reachable: boolean;
  /** '' when reachable. */
  reason: string;
}

export interface PathCheck {
  stretches: PathCheckStretch[];
  reachable_fraction: number;
  steps: number;
  wall_time_s: number;
  real_time_s: number;
  /** The desired points in the current endoscope image [px]. */
  points_px: number[][];
}

export interface PathBody {
  image_points: number[][];
  visibility_rect_px?: number[];
}

export class ApiError extends Error {
  constructor(public status: number, message: string) {
    super(message);
  }
}

async function request<T>(method: string, url: string, body?: unknown): Promise<T> {
  // The header makes every request non-simple: a page of another origin cannot send it
  // without a CORS preflight, which the service refuses (service/same_origin.py).
  const init: RequestInit = { method, headers: { "x-octscan-request": "1" } };
  if (body !== undefined) {
    init.body = JSON.stringify(body);
    (init.headers as Record<string, string>)["content-type"] = "application/json";
  }
  const response = await fetch(url, init);
  const text = await response.text();
  let data: unknown = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = text;
  }
  if (!response.ok) {
    const detail = (data as { detail?: unknown } | null)?.detail;
    const message = typeof detail === "string" ? detail : detail ? JSON.stringify(detail) : `${response.status} ${response.statusText}`;
    throw new ApiError(response.status, message);
  }
  return data as T;
}

export interface LeaseState {
  holder: string | null;
  /** The holder's identity (its token's, not its name): what "mine" compares. */
  holder_id: string | null;
  deadman: boolean;
  enable_age_s: number | null;
  enable_timeout_s: number;
}

export interface WhoAmI {
  name: string;
  id: string;
  role: "viewer" | "operator" | "admin";
  lease: LeaseState;
}

export const api = {
  login: (token: string) => request<{ name: string; role: string }>("POST", "api/login", { token }),
  logout: () => request<unknown>("POST", "api/logout"),
  whoami: () => request<WhoAmI>("GET", "api/whoami"),
  lease: () => request<LeaseState>("GET", "api/lease"),
  takeLease: (takeover: boolean) => request<LeaseState>("POST", "api/lease", { takeover, deadman: true }),
  releaseLease: () => request<LeaseState>("DELETE", "api/lease"),
  status: () => request<ServiceStatus>("GET", "api/status"),
  streams: () => request<Record<string, StreamInfo>>("GET", "api/streams"),
  events: (since = 0) => request<ServiceEvent[]>("GET", `api/events?since=${since}`),
  setPath: (body: PathBody) => request<unknown>("POST", "api/path", body),
  checkPath: (body: PathBody) => request<PathCheck>("POST", "api/path/check", body),
  start: () => request<ScanSummary>("POST", "api/scan/start"),
  pause: () => request<ScanSummary>("POST", "api/scan/pause"),
  resume: () => request<ScanSummary>("POST", "api/scan/resume"),
  abort: () => request<ScanSummary>("POST", "api/scan/abort"),
  home: () => request<HomeStatus>("POST", "api/home"),
  estop: () => request<unknown>("POST", "api/estop"),
  estopReset: () => request<unknown>("POST", "api/estop/reset"),
  ackFaults: () => request<{ cleared: string[] }>("POST", "api/fault/ack"),
  scans: () => request<ScanSummary[]>("GET", "api/scans"),
  metrics: (id: string) => request<Record<string, unknown>>("GET", `api/scans/${id}/metrics`),
  viewer: () => request<{ url: string | null }>("GET", "api/viewer"),
  alongPathUrl: (id: string, version: number) => `api/scans/${id}/along_path.png?v=${version}`,
  reportUrl: (id: string) => `api/scans/${id}/report/report.html`,
  recordingUrl: (id: string) => `api/scans/${id}/recording`,
};

/** Split a binary /ws/frames or /ws/bscans message: [4-byte LE n][n bytes JSON header][JPEG]. */
export function unpack<H>(buffer: ArrayBuffer): { header: H; image: Blob } {
  const n = new DataView(buffer).getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, n))) as H;
  return { header, image: new Blob([new Uint8Array(buffer, 4 + n)], { type: "image/jpeg" }) };
}

function wsUrl(path: string): string {
  const url = new URL(path, window.location.href);
  url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
  return url.toString();
}

/**
 * A WebSocket that reconnects (after 1 s) when the service goes away and comes back.
 * `onMessage` gets text as a string, binary as an ArrayBuffer.
 */
export class Stream {
  private socket: WebSocket | null = null;
  private closed = false;
  connected = false;
  messages = 0;

  /**
   * `window`: the service's flow control (`?window=N`): at most N messages on their way or
   * waiting here; each is acknowledged once handled. A page that falls behind (a loaded machine)
   * then gets fewer, newer messages instead of a queue that makes every task late.
   */
  constructor(
    private path: string,
    private onMessage: (data: string | ArrayBuffer) => void,
    private onState: (connected: boolean) => void = () => {},
    private window: number | null = null,
  ) {
    this.open();
  }

  private open(): void {
    if (this.closed) return;
    const flow = this.window === null ? "" : `${this.path.includes("?") ? "&" : "?"}window=${this.window}`;
    const socket = new WebSocket(wsUrl(this.path + flow));
    socket.binaryType = "arraybuffer";
    socket.onopen = () => {
      this.connected = true;
      this.onState(true);
    };
    socket.onmessage = (event: MessageEvent) => {
      this.messages += 1;
      try {
        this.onMessage(event.data as string | ArrayBuffer);
      } finally {
        if (this.window !== null && socket.readyState === WebSocket.OPEN) socket.send("1");
      }
    };
    socket.onclose = () => {
      const was = this.connected;
      this.connected = false;
      if (was) this.onState(false);
      window.setTimeout(() => this.open(), 1000);
    };
    socket.onerror = () => socket.close();
    this.socket = socket;
  }

  close(): void {
    this.closed = true;
    this.socket?.close();
  }
}

/**
 * The dead-man enable signal of a console holding the control lease: a message every
 * `period_ms` on /ws/enable while `on`; the service pauses the scan when they stop
 * (`service.auth.enable_timeout_s`, 0.5 s).
 *
 * The messages leave from a worker (enable_worker.ts), not from the page's main thread: there a
 * long task of drawing on a loaded machine delayed the timer past the service's timeout and the
 * scan paused with the console open and working. The page posts "alive" to the worker every
 * ALIVE_PERIOD_MS; a page frozen for `stall_ms` stops the messages, and the scan pauses. A hidden
 * page stops them at once (an operator who cannot see the view is not watching the scan; a
 * browser would only slow a hidden page's timers, not a worker's).
 */
export const ALIVE_PERIOD_MS = 250;

export class EnableSignal {
  private worker: Worker | null = null;
  private alive = 0;
  private ping: (() => void) | null = null;
  on = false;
  /** The service's last answer: true while this console holds the lease. */
  held = false;

  constructor(
    private period_ms = 100,
    private stall_ms = 2000,
  ) {}

  start(): void {
    if (this.on) return;
    this.on = true;
    if (this.worker === null) {
      this.worker = new Worker(new URL("./enable_worker.ts", import.meta.url), { type: "module" });
      this.worker.onmessage = (e: MessageEvent<{ type: "held"; held: boolean }>) => {
        this.held = this.on && e.data.held;
      };
    }
    this.worker.postMessage({
      type: "start",
      url: wsUrl("ws/enable"),
      period_ms: this.period_ms,
      stall_ms: this.stall_ms,
    });
    const ping = () => this.worker?.postMessage({ type: document.hidden ? "stall" : "alive" });
    ping();
    this.alive = window.setInterval(ping, ALIVE_PERIOD_MS);
    document.addEventListener("visibilitychange", ping);
    this.ping = ping;
  }

  stop(): void {
    if (!this.on) return;
    this.on = false;
    window.clearInterval(this.alive);
    if (this.ping) document.removeEventListener("visibilitychange", this.ping);
    this.ping = null;
    this.worker?.postMessage({ type: "stop" });
    this.held = false;
  }
}

/** Frames per second over a sliding window, from the times of the frames shown. */
export class RateMeter {
  private times: number[] = [];
  constructor(private windowMs = 2000) {}

  tick(now = performance.now()): void {
    this.times.push(now);
    while (this.times.length && this.times[0] < now - this.windowMs) this.times.shift();
  }

  rate(now = performance.now()): number {
    while (this.times.length && this.times[0] < now - this.windowMs) this.times.shift();
    if (this.times.length < 2) return 0;
    return ((this.times.length - 1) * 1000) / (this.times[this.times.length - 1] - this.times[0]);
  }
}

/** The path set at the service (`GET`/`POST /api/path`): on the tissue, F_c0. */
export interface TissuePath {
  points: number;
  length_mm: number;
  drawn_px: number[][];
  visibility_rect_px: number[];
  /** Where the path lies in the current endoscope image [px]; null without a joint state. */
  current_px: number[][] | null;
}

/** The path set at the service, or null when none is (404). */
export async function getTissuePath(): Promise<TissuePath | null> {
  try {
    return await request<TissuePath>("GET", "api/path");
  } catch (e) {
    if (e instanceof ApiError && e.status === 404) return null;
    throw e;
  }
}

/** Set the next scan's path from pixels of the current frame: the service puts it on the tissue. */
export function setTissuePath(body: PathBody): Promise<TissuePath> {
  return request<TissuePath>("POST", "api/path", body);
}

/** The check of the path set (no body): from the configuration the robot has now. */
export function checkSetPath(): Promise<PathCheck> {
  return request<PathCheck>("POST", "api/path/check");
}

/** `POST /api/estop`'s answer. */
export interface EStopAnswer {
  estop_engaged: boolean;
  controller: boolean;
  scan: ScanSummary | null;
}

export function postEstop(): Promise<EStopAnswer> {
  return request<EStopAnswer>("POST", "api/estop");
}
