// The console: wires the streams to the views and the buttons to the API.

import "./style.css";
import {
  api,
  ApiError,
  CONTACT_NAMES,
  EnableSignal,
  FINAL_SCAN_STATES,
  SCAN_STATES,
  latchedCodes,
  Stream,
  unpack,
  type BScanHeader,
  type FrameHeader,
  type LeaseState,
  type PathCheck,
  type ServiceStatus,
  type Telemetry,
  type WhoAmI,
} from "./api";
import { EndoscopeView } from "./endoscope";
import { EngineerTab } from "./engineer";
import { AlongPathView, BSCAN_MAX_FPS, BScanView } from "./oct";
import { PathEditor, type Point, type Rect, type Tool } from "./path_editor";
import { LivePlots } from "./plots";

const $ = <T extends HTMLElement = HTMLElement>(id: string): T => {
  const el = document.getElementById(id);
  if (!el) throw new Error(`#${id} missing from index.html`);
  return el as T;
};

const ENDED = new Set<string>(FINAL_SCAN_STATES);
const RUNNING = new Set<string>(SCAN_STATES.filter((s) => !ENDED.has(s)));
const CHECK_DEBOUNCE_MS = 400;

interface ConsoleState {
  status: ServiceStatus | null;
  telemetry: Telemetry | null;
  estop: boolean;
  busy: boolean;
}

const state: ConsoleState = { status: null, telemetry: null, estop: false, busy: false };

function banner(text: string, kind: "error" | "info" = "error"): void {
  const el = $("banner");
  el.textContent = text;
  el.dataset.kind = kind;
  el.hidden = false;
  window.clearTimeout((banner as unknown as { timer?: number }).timer);
  (banner as unknown as { timer?: number }).timer = window.setTimeout(() => (el.hidden = true), 8000);
}

function errorText(e: unknown): string {
  if (e instanceof ApiError) return `${e.status}: ${e.message}`;
  if (e instanceof Error) return e.message;
  return String(e);
}

/**
 * Log in: a token in the URL's fragment (the link `octscan demo` prints; the fragment never
 * reaches a server) is exchanged for the service's HttpOnly cookie and removed from the URL;
 * without a valid cookie the login form asks for one. Resolves with who we are.
 */
async function logIn(): Promise<WhoAmI> {
  const fragment = new URLSearchParams(window.location.hash.slice(1)).get("token");
  if (fragment) {
    history.replaceState(null, "", window.location.pathname + window.location.search);
    try {
      await api.login(fragment);
    } catch (e) {
      $("login-error").textContent = `the token in the link was refused (${errorText(e)})`;
    }
  }
  for (;;) {
    try {
      return await api.whoami();
    } catch (e) {
      if (!(e instanceof ApiError) || e.status !== 401) {
        banner(`service unreachable (${errorText(e)}); retrying…`);
        await new Promise((r) => setTimeout(r, 1000));
        continue;
      }
    }
    $("login").hidden = false;
    await new Promise<void>((resolve) => {
      $("login-form").onsubmit = (ev) => {
        ev.preventDefault();
        const token = ($("login-token") as HTMLInputElement).value.trim();
        api
          .login(token)
          .then(() => resolve())
          .catch((err) => ($("login-error").textContent = `refused: ${errorText(err)}`));
      };
    });
    $("login").hidden = true;
  }
}

async function main(): Promise<void> {
  const me = await logIn();
  let status: ServiceStatus;
  for (;;) {
    try {
      status = await api.status();
      break;
    } catch (e) {
      banner(`service unreachable (${errorText(e)}); retrying…`);
      await new Promise((r) => setTimeout(r, 1000));
    }
  }
  state.status = status;
  $("banner").hidden = true;
  const [width_px, height_px] = status.frame_size_px;
  const editor = new PathEditor(width_px, height_px, status.default_visibility_rect_px as Rect);
  const canvas = $<HTMLCanvasElement>("endoscope");
  canvas.style.aspectRatio = `${width_px} / ${height_px}`;
  const view = new EndoscopeView(canvas, editor);
  const bscans = new BScanView($<HTMLCanvasElement>("bscan-polar"), $<HTMLCanvasElement>("bscan-cart"));
  const along = new AlongPathView($("along-path"));
  const plots = new LivePlots($("plots"));
  const engineer = new EngineerTab($("engineer"));
  window.addEventListener("resize", () => plots.resize());

  // The console's own handle for the browser tests and the benchmark: counters, no control.
  (window as unknown as { octscan: unknown }).octscan = {
    view,
    editor,
    stats: () => ({
      frames: view.frames,
      skipped: view.skipped,
      fps: view.fps(),
      bscan_fps: bscans.fps(),
      telemetry: telemetryCount,
      mode: state.telemetry?.mode ?? null,
    }),
  };

  // -- the path check, after each edit ------------------------------------------------------
  let checkVersion = 0;
  let checkTimer = 0;
  const summary = $("check-summary");
  // One check in flight at a time (the service refuses a second one of the same token, 429):
  // a path changed meanwhile is checked when the answer comes.
  let checking = false;
  let recheck = false;
  const runCheck = async (version: number) => {
    if (checking) {
      recheck = true;
      return;
    }
    checking = true;
    try {
      await checkOnce(version);
    } finally {
      checking = false;
      if (recheck) {
        recheck = false;
        void runCheck(checkVersion);
      }
    }
  };
  const checkOnce = async (version: number) => {
    if (me.role === "viewer") {
      summary.dataset.state = "none";
      summary.textContent = "logged in as a viewer: an operator draws and checks paths";
      return;
    }
    if (editor.points.length < 2) {
      view.setCheck(null);
      summary.dataset.state = "none";
      summary.textContent =
        editor.points.length === 0 ? "Draw the scan path on the image." : "Add a second point.";
      return;
    }
    // The check needs the control lease (bounded work per holder): take it when it is free,
    // as Start does; held by someone else, say so rather than check.
    if (!mine()) {
      if (holder !== null) {
        view.setCheck(null);
        summary.dataset.state = "none";
        summary.textContent = `control is held by ${holder}: Take over to check and scan this path`;
        updateButtons();
        return;
      }
      try {
        await takeControl(false);
      } catch (e) {
        if (version !== checkVersion) return;
        summary.dataset.state = "error";
        summary.textContent = `path not checked: ${errorText(e)}`;
        return;
      }
    }
    summary.dataset.state = "checking";
    summary.textContent = "checking the path…";
    try {
      const result: PathCheck = await api.checkPath({
        image_points: editor.points,
        visibility_rect_px: editor.rect,
      });
      if (version !== checkVersion) return; // the path changed meanwhile
      view.setCheck(result);
      const bad = result.stretches.filter((s) => !s.reachable);
      const pct = Math.round(result.reachable_fraction * 100);
      summary.dataset.state = bad.length ? "unreachable" : "ok";
      summary.textContent = bad.length
        ? `${pct}% reachable — ${bad.map((s) => `points ${s.first}–${s.last}: ${s.reason}`).join("; ")}`
        : `whole path reachable (${result.points_px.length} points, checked in ${result.wall_time_s.toFixed(2)} s)`;
    } catch (e) {
      if (version !== checkVersion) return;
      view.setCheck(null);
      summary.dataset.state = "error";
      summary.textContent = `path refused: ${errorText(e)}`;
    }
    updateButtons();
  };
  editor.onChange = () => {
    checkVersion += 1;
    const version = checkVersion;
    view.setCheck(null);
    view.invalidate();
    // The verdict shown is the old path's until the new one's comes: never left on screen
    // (a slow machine's check of the first two points answered before the third was drawn).
    summary.dataset.state = "checking";
    summary.textContent = "checking the path…";
    window.clearTimeout(checkTimer);
    checkTimer = window.setTimeout(() => void runCheck(version), CHECK_DEBOUNCE_MS);
    updateButtons();
  };

  // -- tools and buttons ------------------------------------------------------------------------
  const tools = Array.from(document.querySelectorAll<HTMLButtonElement>(".tool"));
  for (const b of tools) {
    b.addEventListener("click", () => {
      view.tool = b.dataset.tool as Tool;
      tools.forEach((t) => t.classList.toggle("active", t === b));
      canvas.dataset.tool = view.tool;
    });
  }
  $("btn-undo").addEventListener("click", () => editor.undo());
  $("btn-clear").addEventListener("click", () => editor.clear());
  window.addEventListener("keydown", (e) => {
    if ((e.ctrlKey || e.metaKey) && e.key === "z" && !view.scanning) {
      e.preventDefault();
      editor.undo();
    }
  });

  const act = async (what: string, call: () => Promise<unknown>) => {
    state.busy = true;
    updateButtons();
    try {
      await call();
    } catch (e) {
      banner(`${what}: ${errorText(e)}`);
    } finally {
      state.busy = false;
      updateButtons();
    }
  };
  // -- the control lease: this console's while it holds it, with the enable signal ----------
  const enable = new EnableSignal(100);
  let holder: string | null = me.lease.holder;
  let holderId: string | null = me.lease.holder_id;
  // Who holds it is the token's identity: a token of the same name is someone else.
  const mine = () => holderId !== null && holderId === me.id;
  const heldAs = (l: LeaseState) => {
    holder = l.holder;
    holderId = l.holder_id;
  };
  const renderLease = () => {
    const el = $("lease");
    el.dataset.lease = holder === null ? "free" : mine() ? "you" : "other";
    el.textContent = holder === null ? "free" : mine() ? "you" : holder;
    el.title = holder === null ? "no one holds the control lease" : `held by ${holder}`;
    const b = $("btn-control") as HTMLButtonElement;
    b.textContent = mine() ? "Release" : holder === null ? "Take control" : "Take over";
    b.hidden = me.role === "viewer";
    if (mine()) enable.start();
    else enable.stop();
  };
  const takeControl = async (takeover: boolean) => {
    heldAs(await api.takeLease(takeover));
    renderLease();
  };
  $("btn-control").addEventListener("click", () =>
    act("control", async () => {
      if (mine()) heldAs(await api.releaseLease());
      else if (holder !== null && !window.confirm(`Take control from ${holder}? Their scan pauses.`)) return;
      else await takeControl(holder !== null);
      renderLease();
    }),
  );
  window.setInterval(() => {
    api
      .lease()
      .then((l) => {
        if (l.holder_id !== holderId || l.holder !== holder) {
          heldAs(l);
          renderLease();
        }
      })
      .catch(() => undefined);
  }, 1000);
  renderLease();

  $("btn-start").addEventListener("click", () =>
    act("start", async () => {
      if (!mine()) {
        if (holder !== null) throw new Error(`control is held by ${holder}: Take over first`);
        await takeControl(false);
      }
      await api.setPath({ image_points: editor.points as Point[], visibility_rect_px: editor.rect });
      await api.start();
      plots.reset();
    }),
  );
  $("btn-pause").addEventListener("click", () => act("pause", api.pause));
  $("btn-resume").addEventListener("click", () => act("resume", api.resume));
  $("btn-abort").addEventListener("click", () => act("abort", api.abort));
  // Back to the start configuration (after a stall or a fault): the controller lifts the probe
  // off the tissue, then returns; the E-stop stops it.
  $("btn-home").addEventListener("click", () =>
    act("home", async () => {
      if (!mine()) {
        if (holder !== null) throw new Error(`control is held by ${holder}: Take over first`);
        await takeControl(false);
      }
      await api.home();
    }),
  );
  // The E-stop never waits on anything else and is never disabled.
  $("btn-estop").addEventListener("click", () => {
    state.estop = true;
    updateButtons();
    api.estop().catch((e) => banner(`E-STOP FAILED: ${errorText(e)} — use the robot's own stop`));
  });
  $("btn-estop-reset").addEventListener("click", () => act("reset E-stop", api.estopReset));
  $("btn-ack").addEventListener("click", () => act("acknowledge the fault", api.ackFaults));

  // -- tabs -----------------------------------------------------------------------------------
  const showTab = (name: "operate" | "engineer") => {
    $("operate").hidden = name !== "operate";
    $("engineer").hidden = name !== "engineer";
    $("tab-operate").classList.toggle("active", name === "operate");
    $("tab-engineer").classList.toggle("active", name === "engineer");
    $("tab-operate").setAttribute("aria-selected", String(name === "operate"));
    $("tab-engineer").setAttribute("aria-selected", String(name === "engineer"));
    if (name === "engineer") engineer.start();
    else {
      engineer.stop();
      plots.resize();
    }
  };
  $("tab-operate").addEventListener("click", () => showTab("operate"));
  $("tab-engineer").addEventListener("click", () => showTab("engineer"));

  // -- the 3D view ------------------------------------------------------------------------------
  // viser renders with WebGL all the time. Without a GPU (software WebGL) that costs the
  // endoscope view most of its frame rate on a small machine (docs/console.md), so there the
  // 3D view waits for the operator's "Show 3D"; with a GPU it loads at once.
  const frame = $<HTMLIFrameElement>("viewer");
  const link = $<HTMLAnchorElement>("viewer-link");
  const toggle = $<HTMLButtonElement>("btn-3d");
  const note = $("viewer-note");
  let viewerUrl: string | null = null;
  const show3d = (on: boolean) => {
    if (!viewerUrl) return;
    toggle.setAttribute("aria-pressed", String(on));
    toggle.textContent = on ? "Hide 3D" : "Show 3D";
    frame.hidden = !on;
    note.hidden = on;
    if (on && frame.src !== viewerUrl) frame.src = viewerUrl;
    if (!on) frame.removeAttribute("src");
  };
  toggle.addEventListener("click", () => show3d(toggle.getAttribute("aria-pressed") !== "true"));
  api
    .viewer()
    .then(({ url }) => {
      if (!url) {
        note.textContent = "no 3D view (service.viser_port is 0)";
        frame.hidden = true;
        link.hidden = true;
        toggle.hidden = true;
        return;
      }
      viewerUrl = url;
      link.href = url;
      const software = softwareWebGL();
      note.textContent = software
        ? `This browser renders WebGL in software (${software}): the 3D view would slow the endoscope view. Show it when needed.`
        : "";
      show3d(!software);
    })
    .catch(() => undefined);

  // -- streams ----------------------------------------------------------------------------------
  // Each with the service's flow control (`?window=`): a page that falls behind gets the newest
  // messages, not a queue (docs/console.md).
  const STREAM_WINDOW = 2;
  const TELEMETRY_WINDOW = 4;
  let telemetryCount = 0;
  let lastScanId: string | null = null;
  new Stream(
    "ws/frames",
    (data) => {
      if (typeof data === "string") return;
      const { header, image } = unpack<FrameHeader>(data);
      view.showFrame(header, image);
    },
    undefined,
    STREAM_WINDOW,
  );
  // Only as many B-scans as the view draws (BSCAN_MAX_FPS): the rest would be received and
  // dropped, which costs this browser and the web process all the same.
  new Stream(
    `ws/bscans?max_hz=${BSCAN_MAX_FPS}`,
    (data) => {
      if (typeof data === "string") return;
      const { header, image } = unpack<BScanHeader>(data);
      bscans.show(header, image);
    },
    undefined,
    STREAM_WINDOW,
  );
  new Stream(
    "ws/telemetry",
    (data) => {
      if (typeof data !== "string") return;
      const t = JSON.parse(data) as Telemetry;
      telemetryCount += 1;
      state.telemetry = t;
      if (t.scan_id && t.scan_id !== lastScanId) {
        lastScanId = t.scan_id;
        plots.reset();
      }
      plots.push(t);
      along.update(t);
      scheduleTelemetry();
    },
    (connected) => {
      if (!connected) banner("lost the service's telemetry; reconnecting…");
      else $("banner").hidden = true;
    },
    TELEMETRY_WINDOW,
  );

  // The header and text at most once per animation frame.
  let telemetryQueued = false;
  const scheduleTelemetry = () => {
    if (telemetryQueued) return;
    telemetryQueued = true;
    requestAnimationFrame(() => {
      telemetryQueued = false;
      renderTelemetry();
    });
  };

  const renderTelemetry = () => {
    const t = state.telemetry;
    if (!t) return;
    const running = RUNNING.has(t.mode);
    if (view.scanning !== running) {
      view.scanning = running;
      view.invalidate(); // the overlay changes with the next frame otherwise
    }
    let mode: string = t.mode;
    if (mode === "idle" && t.scan_state && ENDED.has(t.scan_state)) mode = t.scan_state;
    if (t.estop_engaged) mode = "fault";
    const modeEl = $("mode");
    modeEl.dataset.mode = mode;
    modeEl.textContent = mode;
    modeEl.title = t.scan_reason ? String(t.scan_reason) : "";
    const contactEl = $("contact");
    const c = running && t.contact_state ? t.contact_state : 0;
    contactEl.dataset.contact = String(c);
    contactEl.textContent = c ? CONTACT_NAMES[c] : "—";
    const bar = $("progress-bar");
    const text = $("progress-text");
    if (running && t.path_points) {
      const k = t.k ?? 0;
      bar.style.width = `${(100 * k) / Math.max(1, t.path_points - 1)}%`;
      text.textContent = `${k + 1}/${t.path_points}`;
    } else if (t.mode === "homing" && t.home) {
      bar.style.width = "0%";
      text.textContent = `home: ${t.home.state}${t.home.steps_left !== null ? `, ${t.home.steps_left} steps left` : ""}`;
    } else if (!running && t.scan_state) {
      text.textContent = `last scan: ${t.scan_state}`;
      text.title = t.scan_reason ? String(t.scan_reason) : "";
    } else {
      bar.style.width = "0%";
      text.textContent = "no scan";
    }
    const why = $("why");
    why.dataset.still = t.why_still ?? "";
    why.textContent = t.why_still ? `not moving: ${t.why_still}` : running ? "moving" : t.mode === "homing" ? "moving home" : "—";
    state.estop = Boolean(t.estop_engaged) || (state.estop && t.mode !== "idle");
    updateButtons();
  };

  const updateButtons = () => {
    const t = state.telemetry;
    const mode = t?.mode ?? "idle";
    const running = RUNNING.has(mode);
    const alive = t?.bridge_alive ?? false;
    const estop = state.estop || Boolean(t?.estop_engaged);
    const latched = latchedCodes(t?.fault_latched);
    const set = (id: string, enabled: boolean) => (($(id) as HTMLButtonElement).disabled = !enabled || state.busy);
    const operator = me.role !== "viewer";
    set("btn-start", operator && !running && alive && !estop && !latched.length && editor.points.length >= 2);
    set("btn-pause", running && mode !== "paused");
    set("btn-resume", operator && mode === "paused");
    set("btn-abort", operator && running);
    set("btn-home", operator && !running && mode !== "homing" && alive && !estop && !latched.length);
    $("btn-estop-reset").hidden = !estop;
    const ack = $("btn-ack") as HTMLButtonElement;
    ack.hidden = !latched.length || running;
    ack.disabled = !operator || state.busy;
    ack.textContent = latched.length ? `Acknowledge ${latched.join(", ")}` : "Acknowledge fault";
    document.body.dataset.latched = latched.join(",");
    document.body.dataset.estop = String(estop);
    for (const id of ["btn-undo", "btn-clear", ...tools.map((b) => b.id)]) ($(id) as HTMLButtonElement).disabled = running;
  };

  // The browser's own frame rates, twice a second.
  window.setInterval(() => {
    const fps = view.fps();
    const el = $("fps");
    el.dataset.fps = fps.toFixed(1);
    el.textContent = `${fps.toFixed(1)} fps (camera ${status.camera_rate_hz.toFixed(0)} Hz)`;
    $("bscan-fps").textContent = `${bscans.fps().toFixed(1)} fps (OCT ${status.oct_rate_hz.toFixed(0)} Hz)`;
  }, 500);

  // A path set elsewhere (the API, a script) shows dimmed where it lies in the image now
  // (the idle overlay); drawing a new one replaces it at Start.
  updateButtons();
}

/** The renderer's name when WebGL runs in software (no GPU), else null. */
function softwareWebGL(): string | null {
  const gl = document.createElement("canvas").getContext("webgl");
  if (!gl) return "no WebGL";
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  const renderer = String(info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER));
  gl.getExtension("WEBGL_lose_context")?.loseContext();
  return /swiftshader|llvmpipe|softpipe|software/i.test(renderer) ? renderer : null;
}

void main();
