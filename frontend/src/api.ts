// The service's REST API and streams, typed (see docs/service.md). All I/O of the console goes
// through this file.

import type { components, paths } from "./generated/api";
import { finalScanStateValues, scanStateValues } from "./generated/api";

// The wire types are generated from the service's OpenAPI document (frontend/src/generated/api.ts:
// `bash scripts/api_types.sh`; docs/console.md, "Types across the wire"). Only names and
// helpers are added here.
type Schemas = components["schemas"];

/** A scan's state (octscan.states.ScanState). */
export type ScanState = Schemas["ScanState"];
/** idle, homing (POST /api/home moving), or a scan's state; done, aborted, fault and stalled are final. */
export type Mode = Schemas["Telemetry"]["mode"];
/** A scan's final states (stalled: the path not done, the robot fine; Home is the way back). */
export type FinalScanState = Schemas["FinalScanState"];

export const SCAN_STATES: readonly ScanState[] = scanStateValues;
/** octscan.states.FINAL_STATES, from the generated types. */
export const FINAL_SCAN_STATES: readonly FinalScanState[] = finalScanStateValues;

/** The last motion home (GET /api/home): lift off the tissue along m, then to q_initial. */
export type HomeStatus = Schemas["HomeStatus"];

/** Contact state of Section IV-D: 1 no object, 2 near, 3 contact. */
export type ContactState = NonNullable<Schemas["Telemetry"]["contact_state"]>;

export const CONTACT_NAMES: Record<number, string> = { 1: "no object", 2: "near", 3: "contact" };

/** One message of /ws/telemetry: one control step (or one idle/paused period). */
export type Telemetry = Schemas["Telemetry"];
/** The overlay carried by each /ws/frames header. */
export type Overlay = Schemas["Overlay"];
/** The JSON header of a /ws/frames message. */
export type FrameHeader = Schemas["FrameHeader"];
/** The JSON header of a /ws/bscans message. */
export type BScanHeader = Schemas["BScanHeader"];
/** The service's answer to each /ws/enable message: "1" the lease is this console's. */
export type EnableReply = Schemas["EnableReply"];

export type ScanSummary = Schemas["ScanSummary"];
export type BridgeInfo = Schemas["BridgeInfo"];
export type ServiceEvent = Schemas["Event"];
/** What an operator must acknowledge before the next scan (POST /api/fault/ack). */
export type FaultLatched = Schemas["FaultLatched"];

export function latchedCodes(f: FaultLatched | null | undefined): string[] {
  if (!f) return [];
  return [...(f.service ? [f.service.code] : []), ...f.bridge];
}

export type ServiceStatus = Schemas["ServiceStatus"];
export type StreamInfo = Schemas["StreamInfo"];
/** Desired points first..last (inclusive) with one verdict (octscan.service.path_check). */
export type PathCheckStretch = Schemas["PathCheckStretch"];
export type PathCheck = Schemas["PathCheckAnswer"];
export type PathBody = Schemas["PathRequest"];
export type LeaseState = Schemas["LeaseState"];
export type WhoAmI = Schemas["WhoAmI"];

export class ApiError extends Error {
  constructor(public status: number, message: string) {
    super(message);
  }
}

type Method = "get" | "post" | "delete";
/** The operation `method` of `path` in the OpenAPI document. */
type Operation<P extends keyof paths, M extends Method> = NonNullable<paths[P][M]>;
/** Its 200 answer's JSON. */
type Answer<P extends keyof paths, M extends Method> =
  Operation<P, M> extends { responses: { 200: { content: { "application/json": infer R } } } } ? R : never;
/** Its JSON body (never: it takes none). */
type Body<P extends keyof paths, M extends Method> =
  Operation<P, M> extends { requestBody?: { content: { "application/json": infer B } } } ? B : never;
type PathParams<P extends keyof paths, M extends Method> =
  Operation<P, M> extends { parameters: { path: infer A } } ? A : never;
type QueryParams<P extends keyof paths, M extends Method> =
  Operation<P, M> extends { parameters: { query?: infer Q } } ? Q : never;

interface RequestOptions<P extends keyof paths, M extends Method> {
  body?: Body<P, M>;
  path?: PathParams<P, M>;
  query?: QueryParams<P, M>;
}

/** The URL of `path` (a key of the OpenAPI document), relative to the console's page. */
function urlOf(path: string, params?: unknown, query?: unknown): string {
  let url = path.replace(/^\//, "").replace(/\{(\w+)\}/g, (_, name: string) => {
    const value = (params as Record<string, unknown> | undefined)?.[name];
    if (value === undefined) throw new Error(`${path}: no value for {${name}}`);
    return encodeURIComponent(String(value));
  });
  const search = new URLSearchParams();
  for (const [key, value] of Object.entries((query ?? {}) as Record<string, unknown>)) if (value !== undefined && value !== null) search.set(key, String(value));
  if ([...search.keys()].length) url += `?${search.toString()}`;
  return url;
}

/**
 * A request to one operation of the service's OpenAPI document: its body, path and query typed
 * from it, its answer typed as the document's 200 answer (generated/api.ts).
 */
async function request<P extends keyof paths, M extends Method>(
  method: M,
  path: P,
  options: RequestOptions<P, M> = {},
): Promise<Answer<P, M>> {
  // The header makes every request non-simple: a page of another origin cannot send it
  // without a CORS preflight, which the service refuses (service/same_origin.py).
  const init: RequestInit = { method: method.toUpperCase(), headers: { "x-octscan-request": "1" } };
  if (options.body !== undefined) {
    init.body = JSON.stringify(options.body);
    (init.headers as Record<string, string>)["content-type"] = "application/json";
  }
  const response = await fetch(urlOf(path, options.path, options.query), init);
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
  return data as Answer<P, M>;
}

export const api = {
  login: (token: string) => request("post", "/api/login", { body: { token } }),
  logout: () => request("post", "/api/logout"),
  whoami: () => request("get", "/api/whoami"),
  lease: () => request("get", "/api/lease"),
  takeLease: (takeover: boolean) => request("post", "/api/lease", { body: { takeover, deadman: true } }),
  releaseLease: () => request("delete", "/api/lease"),
  status: () => request("get", "/api/status"),
  streams: () => request("get", "/api/streams"),
  events: (since = 0) => request("get", "/api/events", { query: { since } }),
  setPath: (body: PathBody) => request("post", "/api/path", { body }),
  checkPath: (body: PathBody) => request("post", "/api/path/check", { body }),
  start: () => request("post", "/api/scan/start"),
  pause: () => request("post", "/api/scan/pause"),
  resume: () => request("post", "/api/scan/resume"),
  abort: () => request("post", "/api/scan/abort"),
  home: () => request("post", "/api/home"),
  estop: () => request("post", "/api/estop"),
  estopReset: () => request("post", "/api/estop/reset"),
  ackFaults: () => request("post", "/api/fault/ack"),
  scans: () => request("get", "/api/scans"),
  metrics: (id: string) => request("get", "/api/scans/{scan_id}/metrics", { path: { scan_id: id } }),
  viewer: () => request("get", "/api/viewer"),
  alongPathUrl: (id: string, version: number) => `${urlOf("/api/scans/{scan_id}/along_path.png", { scan_id: id })}?v=${version}`,
  reportUrl: (id: string) => urlOf("/api/scans/{scan_id}/report/{name}", { scan_id: id, name: "report.html" }),
  recordingUrl: (id: string) => urlOf("/api/scans/{scan_id}/recording", { scan_id: id }),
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
 * ALIVE_PERIOD_MS; a page frozen for `stall_ms` (`service.auth.page_stall_s`) stops the messages,
 * and the scan pauses. A hidden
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

/** The path set at the service (`GET`/`POST /api/path`): on the tissue, F_c0; ``current_px``
 * is where it lies in the current endoscope image [px] (null without a joint state). */
export type TissuePath = Schemas["PathResponse"];

/** The path set at the service, or null when none is (404). */
export async function getTissuePath(): Promise<TissuePath | null> {
  try {
    return await request("get", "/api/path");
  } catch (e) {
    if (e instanceof ApiError && e.status === 404) return null;
    throw e;
  }
}

/** Set the next scan's path from pixels of the current frame: the service puts it on the tissue. */
export function setTissuePath(body: PathBody): Promise<TissuePath> {
  return request("post", "/api/path", { body });
}

/** The check of the path set (no body): from the configuration the robot has now. */
export function checkSetPath(): Promise<PathCheck> {
  return request("post", "/api/path/check");
}

/** `POST /api/estop`'s answer. */
export type EStopAnswer = Awaited<ReturnType<typeof api.estop>>;

export function postEstop(): Promise<EStopAnswer> {
  return api.estop();
}
