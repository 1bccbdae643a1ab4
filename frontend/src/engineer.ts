// The engineer's tab: the bridge's health, the service's input streams, its event log and the
// scans it knows, from the REST API, polled once a second while the tab is visible.

import { api, ApiError, latchedCodes, type ScanSummary, type ServiceEvent, type ServiceStatus, type StreamInfo } from "./api";
import "./panels.css";

const POLL_MS = 1000;
const MAX_EVENTS = 500;
/** Streams other than frames and B-scans are stale after this long [s]. */
const OTHER_STALE_S = 0.5;
/** Streams that carry events, not a periodic signal: their age says when the last one came, not
 * that something went silent (bridge/keys.py: FAULT). */
const EVENT_STREAMS = new Set(["fault"]);

/** Events alike but for a measured quantity ("no heartbeat for 267 ms", "... 259 ms") fold into
 * one row, which shows the latest text; ids and counts without a unit keep rows apart. */
function foldKey(text: string): string {
  return text.replace(/\d+(\.\d+)?(?=\s*(ms|s|Hz|mm|px|%)\b)/g, "#");
}

function periodic(key: string): boolean {
  return !EVENT_STREAMS.has(key.split("/").pop() ?? key);
}
const BRIDGE_STATES: Record<number, string> = { 0: "OK", 1: "holding", 2: "E-stop", 3: "fault" };
const METRIC_KEYS = ["image_err_px_mean", "image_err_px_max", "orientation_err_mean", "contact_ratio", "path_coverage", "steps"];

function el<K extends keyof HTMLElementTagNameMap>(tag: K, className = "", text = ""): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  if (className) e.className = className;
  if (text) e.textContent = text;
  return e;
}

/** A table with its test id and header row; its body to fill. */
function table(className: string, testid: string, headers: string[]): [HTMLTableElement, HTMLTableSectionElement] {
  const t = el("table", className);
  t.dataset.testid = testid;
  const head = t.createTHead().insertRow();
  for (const h of headers) head.append(el("th", "", h));
  return [t, t.createTBody()];
}

function two(n: number, width = 2): string {
  return String(n).padStart(width, "0");
}

/** Wall-clock time of a Unix time [s] as HH:MM:SS.mmm (local time). */
function clockTime(time_s: number): string {
  if (!Number.isFinite(time_s)) return "--:--:--.---";
  const d = new Date(time_s * 1000);
  return `${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())}.${two(d.getMilliseconds(), 3)}`;
}

function fixed(v: unknown, digits: number): string {
  return typeof v === "number" && Number.isFinite(v) ? v.toFixed(digits) : "—";
}

function duration(s: ScanSummary): string {
  if (!Number.isFinite(s.started_at_s)) return "—";
  if (s.ended_at_s == null) return `${fixed(Date.now() / 1000 - s.started_at_s, 1)} s (running)`;
  return `${fixed(s.ended_at_s - s.started_at_s, 1)} s`;
}

/** A short reason for a failed request. */
function why(error: unknown): string {
  if (error instanceof ApiError) return `${error.status}: ${error.message}`;
  return "service unreachable";
}

/** A failure that says the service itself is not there (not a refusal of one request). */
function unreachable(error: unknown): boolean {
  return !(error instanceof ApiError) || error.status >= 500;
}

/** The stream's expected period [s] from its key: camera frames, B-scans, or anything else. */
function staleAfter_s(key: string, status: ServiceStatus | null): number {
  const k = key.toLowerCase();
  const rate = (hz: number | undefined) => (hz && hz > 0 ? 3 / hz : OTHER_STALE_S);
  if (k.includes("frame") || k.includes("camera")) return rate(status?.camera_rate_hz);
  if (k.includes("bscan") || k.includes("oct")) return rate(status?.oct_rate_hz);
  return OTHER_STALE_S;
}

/** The engineer's view of the service: bridge health, streams, events and scans. */
export class EngineerTab {
  private timer: number | null = null;
  private running = false;
  private busy = false;
  private status: ServiceStatus | null = null;
  private lastEventN = 0;
  private readonly unreachableLine: HTMLElement;
  private readonly health: HTMLElement;
  private readonly healthValues = new Map<string, HTMLElement>();
  private readonly streamBody: HTMLTableSectionElement;
  private readonly streamNote: HTMLElement;
  private readonly streamRows = new Map<string, HTMLTableCellElement[]>();
  private readonly eventBody: HTMLTableSectionElement;
  private readonly eventNote: HTMLElement;
  private readonly eventFilter: HTMLElement;
  private readonly eventRows = new Map<string, { row: HTMLTableRowElement; time: HTMLElement; text: Text; times: HTMLElement; count: number; first: string }>();
  private readonly kindBoxes = new Map<string, HTMLInputElement>();
  private readonly hiddenKinds = new Set<string>();
  private readonly scanBody: HTMLTableSectionElement;
  private readonly scanNote: HTMLElement;
  private readonly metricsBox: HTMLElement;
  private shownScans = "";
  private selectedScan: string | null = null;
  private metricsRequest = 0;

  constructor(root: HTMLElement) {
    root.classList.add("engineer-tab");
    this.unreachableLine = el("div", "unreachable", "service unreachable");
    this.unreachableLine.dataset.testid = "service-unreachable";
    this.unreachableLine.hidden = true;

    // Bridge health: a definition list of named fields.
    this.health = el("section", "eng-box");
    this.health.dataset.testid = "bridge-health";
    this.health.append(el("h3", "", "bridge"));
    const dl = el("dl", "health");
    const fields: [string, string][] = [
      ["robot", "robot"],
      ["alive", "alive"],
      ["since", "connected since"],
      ["heartbeat", "heartbeat age"],
      ["watchdog", "heartbeat watchdog"],
      ["state", "bridge state"],
      ["time-mode", "time mode"],
      ["faults", "active faults"],
      ["estop", "E-stop"],
      ["latched", "latched faults"],
      ["perception", "perception mode"],
      ["loop", "loop rate"],
    ];
    for (const [key, label] of fields) {
      const dd = el("dd", "", "—");
      dd.dataset.field = key;
      dd.dataset.testid = `bridge-${key}`;
      this.healthValues.set(key, dd);
      dl.append(el("dt", "", label), dd);
    }
    this.health.append(dl);

    // Streams.
    const streams = el("section", "eng-box");
    streams.append(el("h3", "", "streams from the bridge"));
    const [streamTable, streamBody] = table("eng-table", "stream-table",
      ["stream", "received", "rate [Hz]", "age [ms]", "rejected", "last seq"]);
    this.streamBody = streamBody;
    this.streamNote = el("div", "eng-note");
    streams.append(streamTable, this.streamNote);

    // Events.
    const events = el("section", "eng-box wide");
    events.append(el("h3", "", "events"));
    this.eventFilter = el("div", "event-filter");
    this.eventFilter.dataset.testid = "event-filter";
    this.eventFilter.append(el("span", "filter-title", "kinds shown:"));
    events.append(this.eventFilter);
    const eventWrap = el("div", "scroll");
    const [eventTable, eventBody] = table("eng-table events", "event-log", ["time", "kind", "text"]);
    this.eventBody = eventBody;
    this.eventNote = el("div", "eng-note");
    eventWrap.append(eventTable);
    events.append(eventWrap, this.eventNote);

    // Scans.
    const scans = el("section", "eng-box wide");
    scans.append(el("h3", "", "scans"));
    const scanWrap = el("div", "scroll");
    const [scanTable, scanBody] = table("eng-table scans", "scan-list",
      ["id", "state", "reason", "steps", "path points", "duration", "", ""]);
    this.scanBody = scanBody;
    this.scanNote = el("div", "eng-note");
    this.metricsBox = el("div", "metrics-box", "click a scan for its metrics");
    this.metricsBox.dataset.testid = "scan-metrics";
    scanWrap.append(scanTable);
    scans.append(scanWrap, this.scanNote, this.metricsBox);

    root.append(this.unreachableLine, this.health, streams, events, scans);
  }

  /** Start polling (the tab became visible); stop() when hidden. Poll every 1 s. */
  start(): void {
    if (this.running) return;
    this.running = true;
    this.tick();
  }

  /** Stop polling (the tab was hidden); a poll in flight still lands. */
  stop(): void {
    this.running = false;
    if (this.timer !== null) window.clearTimeout(this.timer);
    this.timer = null;
  }

  /** One poll, then the next one POLL_MS after it started (never two at once). */
  private tick(): void {
    if (!this.running || this.busy) return;
    this.busy = true;
    const started_ms = performance.now();
    this.poll()
      .catch(() => {
        // poll() handles its own failures; nothing may escape to the console
      })
      .finally(() => {
        this.busy = false;
        if (!this.running) return;
        const wait_ms = Math.max(0, POLL_MS - (performance.now() - started_ms));
        this.timer = window.setTimeout(() => {
          this.timer = null;
          this.tick();
        }, wait_ms);
      });
  }

  private async poll(): Promise<void> {
    const [status, streams, scans] = await Promise.allSettled([api.status(), api.streams(), api.scans()]);
    const down = [status, streams, scans].some((r) => r.status === "rejected" && unreachable(r.reason));
    this.unreachableLine.hidden = !down;
    if (status.status === "fulfilled") {
      const s = status.value;
      // The service restarted (its event numbers started over): start the log over.
      const numbers = (Array.isArray(s.events) ? s.events : []).map((e) => e?.n).filter((n): n is number => typeof n === "number");
      if (numbers.length > 0 && Math.max(...numbers) < this.lastEventN) {
        this.lastEventN = 0;
        this.eventBody.replaceChildren();
        this.eventRows.clear();
      }
      this.status = s;
      this.renderHealth(s);
    }
    if (streams.status === "fulfilled") {
      this.renderStreams(streams.value);
      this.streamNote.textContent = "";
    } else {
      this.streamNote.textContent = `streams unavailable (${why(streams.reason)})`;
    }
    if (scans.status === "fulfilled") {
      this.renderScans(scans.value);
      this.scanNote.textContent = "";
    } else {
      this.scanNote.textContent = `scans unavailable (${why(scans.reason)})`;
    }
    try {
      this.renderEvents(await api.events(this.lastEventN));
      this.eventNote.textContent = "";
    } catch (error) {
      this.eventNote.textContent = `events unavailable (${why(error)})`;
    }
  }

  private setField(key: string, text: string, cls = ""): void {
    const dd = this.healthValues.get(key);
    if (!dd) return;
    dd.textContent = text;
    dd.className = cls;
  }

  private renderHealth(s: ServiceStatus): void {
    const b = s.bridge;
    this.setField("robot", b?.robot ?? "—");
    this.setField("alive", b?.alive ? "alive" : "lost", b?.alive ? "good" : "bad");
    if (b && Number.isFinite(b.since_s)) {
      // since_s is how long ago the bridge last appeared or vanished
      const at = clockTime(Date.now() / 1000 - b.since_s);
      this.setField("since", b.alive ? `${at} (${fixed(b.since_s, 1)} s ago)` : `lost at ${at} (${fixed(b.since_s, 1)} s ago)`);
    } else {
      this.setField("since", "—");
    }
    const hb_ms = b?.heartbeat_age_s == null ? null : b.heartbeat_age_s * 1000;
    this.setField("heartbeat", hb_ms === null ? "—" : `${fixed(hb_ms, 0)} ms`, hb_ms !== null && hb_ms > 100 ? "bad" : "");
    const silence_ms = b?.heartbeat_silence_s == null ? null : b.heartbeat_silence_s * 1000;
    const longest_ms = (b?.max_silence_s ?? 0) * 1000;
    this.setField(
      "watchdog",
      silence_ms === null ? "—" : `silence ${fixed(silence_ms, 0)} ms, longest ${fixed(longest_ms, 0)} ms, losses ${b?.losses ?? 0}`,
      (b?.losses ?? 0) > 0 ? "warn" : "",
    );
    const latched = latchedCodes(s.fault_latched);
    this.setField("latched", latched.length ? latched.join(", ") : "none", latched.length ? "bad" : "");
    const state = b?.state;
    const word = state == null ? "—" : (BRIDGE_STATES[state] ?? `unknown (${state})`);
    this.setField("state", word, state === 0 ? "good" : state === 1 ? "warn" : state == null ? "" : "bad");
    this.setField("time-mode", b?.time_mode ?? "—");
    const faults = b?.active_faults ?? [];
    this.setField("faults", faults.length ? faults.join(", ") : "none", faults.length ? "bad" : "");
    this.setField("estop", s.estop_engaged ? "engaged" : "released", s.estop_engaged ? "bad" : "");
    this.setField("perception", s.perception_mode ?? "—");
    this.setField("loop", `${fixed(s.loop_hz, 1)} Hz`);
  }

  private renderStreams(streams: Record<string, StreamInfo>): void {
    const keys = Object.keys(streams ?? {}).sort();
    for (const key of keys) {
      const info = streams[key];
      let cells = this.streamRows.get(key);
      if (!cells) {
        const row = this.streamBody.insertRow();
        row.dataset.stream = key;
        cells = [];
        for (let i = 0; i < 6; i++) cells.push(row.insertCell());
        cells[0].textContent = key;
        this.streamRows.set(key, cells);
      }
      cells[1].textContent = String(info?.received ?? "—");
      cells[2].textContent = fixed(info?.rate_hz, 1);
      const age_s = info?.age_s;
      cells[3].textContent = age_s == null ? "—" : fixed(age_s * 1000, 0);
      if (periodic(key)) {
        cells[3].className = age_s == null || age_s > staleAfter_s(key, this.status) ? "bad" : "";
        cells[3].title = "";
      } else {
        cells[3].className = "event-age";
        cells[3].title = "events only: the time since the last one, not a staleness";
      }
      const rejected = (info?.rejected_malformed ?? 0) + (info?.rejected_version ?? 0);
      cells[4].textContent = String(rejected);
      cells[4].className = rejected > 0 ? "warn" : "";
      cells[4].title = `malformed ${info?.rejected_malformed ?? 0}, wrong version ${info?.rejected_version ?? 0}`;
      cells[5].textContent = String(info?.last_seq ?? "—");
    }
    // Streams that went away.
    for (const [key, cells] of this.streamRows) {
      if (!(key in (streams ?? {}))) {
        cells[0].parentElement?.remove();
        this.streamRows.delete(key);
      }
    }
  }

  /** New events into the log, newest at the top: a repeat of an event already listed (same kind,
   * same text) folds into its row ("bridge lost ×12", the time of the last one; the first in the
   * row's title) and moves it to the top. */
  private renderEvents(events: ServiceEvent[]): void {
    if (!Array.isArray(events) || events.length === 0) return;
    const fresh = events.filter((e) => typeof e.n === "number" && e.n > this.lastEventN).sort((a, b) => a.n - b.n);
    for (const e of fresh) {
      this.lastEventN = e.n;
      const kind = String(e.kind ?? "");
      const text = String(e.text ?? "");
      const key = `${kind}\u0000${foldKey(text)}`;
      const folded = this.eventRows.get(key);
      if (folded) {
        folded.count += 1;
        folded.time.textContent = clockTime(e.time_s);
        folded.text.nodeValue = text;
        folded.times.textContent = `×${folded.count}`;
        folded.row.dataset.n = String(e.n);
        folded.row.dataset.count = String(folded.count);
        folded.row.title = `${folded.count} times, first at ${folded.first}, last at ${clockTime(e.time_s)}`;
        this.eventBody.prepend(folded.row);
        continue;
      }
      const row = el("tr");
      row.dataset.n = String(e.n);
      row.dataset.kind = kind;
      row.dataset.count = "1";
      const time = el("td", "time", clockTime(e.time_s));
      const body = el("td", "text");
      const textNode = document.createTextNode(text);
      const times = el("span", "times");
      body.append(textNode, " ", times);
      row.append(time, el("td", `kind kind-${kind.replace(/[^a-z0-9_-]/gi, "")}`, kind), body);
      row.hidden = this.hiddenKinds.has(kind);
      this.eventBody.prepend(row);
      this.eventRows.set(key, { row, time, text: textNode, times, count: 1, first: clockTime(e.time_s) });
      this.addKind(kind);
    }
    while (this.eventBody.rows.length > MAX_EVENTS) {
      const last = this.eventBody.lastElementChild;
      if (!last) break;
      for (const [key, f] of this.eventRows) if (f.row === last) this.eventRows.delete(key);
      last.remove();
    }
  }

  /** A checkbox in the log's kind filter, the first time a kind shows up. */
  private addKind(kind: string): void {
    if (this.kindBoxes.has(kind)) return;
    const label = el("label", "kind-filter");
    const box = el("input");
    box.type = "checkbox";
    box.checked = !this.hiddenKinds.has(kind);
    box.dataset.kind = kind;
    box.addEventListener("change", () => {
      if (box.checked) this.hiddenKinds.delete(kind);
      else this.hiddenKinds.add(kind);
      for (const row of this.eventBody.rows) row.hidden = this.hiddenKinds.has(row.dataset.kind ?? "");
    });
    label.append(box, ` ${kind || "(none)"}`);
    this.kindBoxes.set(kind, box);
    const sorted = [...this.kindBoxes.keys()].sort();
    this.eventFilter.insertBefore(label, this.eventFilter.children[sorted.indexOf(kind) + 1] ?? null);
  }

  private renderScans(scans: ScanSummary[]): void {
    if (!Array.isArray(scans)) return;
    const sorted = [...scans].sort((a, b) => (b.started_at_s ?? 0) - (a.started_at_s ?? 0));
    // Rebuild only when something changed (a running scan changes every poll).
    const signature = JSON.stringify(sorted.map((s) => [s.id, s.state, s.reason, s.steps, s.path_points, s.ended_at_s, s.report]));
    const running = sorted.some((s) => s.ended_at_s == null || s.report === "pending");
    if (signature === this.shownScans && !running) return;
    this.shownScans = signature;
    const rows = sorted.map((s) => {
      const row = el("tr");
      row.dataset.scan = s.id;
      if (s.id === this.selectedScan) row.classList.add("selected");
      const report = el("a", "", "report");
      report.href = api.reportUrl(s.id);
      report.target = "_blank";
      report.rel = "noopener";
      const recording = el("a", "", "recording .mcap");
      recording.href = api.recordingUrl(s.id);
      recording.target = "_blank";
      recording.rel = "noopener";
      report.dataset.testid = "scan-report-link";
      recording.dataset.testid = "scan-recording-link";
      for (const a of [report, recording]) a.addEventListener("click", (ev) => ev.stopPropagation());
      const cells = [s.id, s.state, s.reason, String(s.steps), String(s.path_points), duration(s)].map((text, i) => el("td", i === 2 ? "text" : "", text ?? ""));
      const rc = el("td");
      // A scan's report is written just after it ended (with at least one step).
      if (s.report === "written") rc.append(report);
      else if (s.ended_at_s == null) rc.textContent = "running";
      else if (s.report === "pending") rc.textContent = "report pending";
      else if (s.report === "skipped") rc.textContent = "report skipped (worker behind)";
      else rc.textContent = s.report === "failed" ? "report failed" : "no steps";
      const mc = el("td");
      mc.append(recording);
      row.append(...cells, rc, mc);
      row.addEventListener("click", () => this.showMetrics(s.id));
      return row;
    });
    this.scanBody.replaceChildren(...rows);
  }

  private showMetrics(id: string): void {
    this.selectedScan = id;
    for (const row of this.scanBody.rows) row.classList.toggle("selected", row.dataset.scan === id);
    const request = ++this.metricsRequest;
    this.metricsBox.textContent = `scan ${id}: loading metrics…`;
    api
      .metrics(id)
      .then((m) => {
        if (request !== this.metricsRequest) return; // another row was clicked meanwhile
        const dl = el("dl", "metrics");
        for (const key of METRIC_KEYS) {
          const v = m?.[key];
          const text = typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toPrecision(4)) : v == null ? "—" : String(v);
          const dd = el("dd", "", text);
          dd.dataset.metric = key;
          dl.append(el("dt", "", key), dd);
        }
        this.metricsBox.replaceChildren(el("div", "metrics-title", `scan ${id}`), dl);
      })
      .catch((error: unknown) => {
        if (request !== this.metricsRequest) return;
        const text =
          error instanceof ApiError && error.status === 409
            ? `scan ${id}: no metrics yet (${error.message})`
            : `scan ${id}: metrics unavailable (${why(error)})`;
        this.metricsBox.replaceChildren(el("div", "bad", text));
      });
  }
}
