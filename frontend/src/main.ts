// The console: wires the streams to the views and the buttons to the API.

import "./style.css";
import {
  api,
  ApiError,
  CONTACT_NAMES,
  EnableSignal,
  latchedCodes,
  Stream,
  unpack,
  type BScanHeader,
  type FrameHeader,
  type LeaseState,
  type ServiceStatus,
  type Telemetry,
  type WhoAmI,
} from "./api";
import { EndoscopeView } from "./endoscope";
import { EngineerTab } from "./engineer";
import { AlongPathView, BSCAN_MAX_FPS, BScanView } from "./oct";
import { PathEditor, type Rect, type Tool } from "./path_editor";
import { askPartial, drawAgainButton } from "./path_controls";
import { PathFlow } from "./path_flow";
import { LivePlots } from "./plots";
import { EStop, isRunning, shownMode, startBlocked } from "./safety";

const $ = <T extends HTMLElement = HTMLElement>(id: string): T => {
  const el = document.getElementById(id);
  if (!el) throw new Error(`#${id} missing from index.html`);
  return el as T;
};

interface ConsoleState {
  status: ServiceStatus | null;
  telemetry: Telemetry | null;
  busy: boolean;
}

const state: ConsoleState = { status: null, telemetry: null, busy: false };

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
    flow: () => flow,
    stats: () => ({
      frames: view.frames,
      skipped: view.skipped,
      fps: view.fps(),
      bscan_fps: bscans.fps(),
      telemetry: telemetryCount,
      mode: state.telemetry?.mode ?? null,
    }),
  };

  // -- the path: drawn, checked, set on the tissue (path_flow.ts) ----------------------------
  const summary = $("check-summary");
  const flow = new PathFlow({
    editor,
    view,
    summary,
    viewer: me.role === "viewer",
    // The check needs the control lease (bounded work per holder): take it when it is free,
    // as Start does; held by someone else, say so rather than check.
    control: async () => {
      if (mine()) return null;
      if (holder !== null) return `control is held by ${holder}: Take over to check and scan this path`;
      try {
        await takeControl(false);
        return null;
      } catch (e) {
        return `path not checked: ${errorText(e)}`;
      }
    },
    update: () => updateButtons(),
  });
  const drawAgain = drawAgainButton($("btn-clear"), () => flow.drawAgain());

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
  // The page's stall bound from the service (service.auth.page_stall_s): a page frozen that long
  // stops the signal; a loaded machine's tests give it more room than the 2 s default.
  const enable = new EnableSignal(100, 1000 * me.lease.page_stall_s);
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
      // The path set on the tissue (the check set it); a partly reachable one after the
      // operator's yes, asked once per check.
      const why = flow.blocked();
      if (why) throw new Error(why);
      const question = flow.question();
      if (question) {
        if (!(await askPartial(question))) return;
        flow.agreed();
      }
      await api.start();
      flow.commit();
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
  // The E-stop never waits on anything else and is never disabled (safety.ts).
  const estop = new EStop(
    $<HTMLButtonElement>("btn-estop"),
    () => renderTelemetry(),
    (text) => banner(`E-STOP FAILED: ${text} — use the robot's own stop`),
  );
  $("btn-estop-reset").addEventListener("click", () =>
    act("reset E-stop", async () => {
      estop.resetting();
      try {
        await api.estopReset();
        estop.resetAnsweredOk();
      } catch (e) {
        estop.resetFailed();
        throw e;
      }
    }),
  );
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
      const was = state.telemetry?.mode;
      state.telemetry = t;
      estop.fromTelemetry(t);
      // Back to idle (a scan's end, an E-stop, Home): the path on the tissue is checked again
      // from where the robot is now.
      if (was !== undefined && was !== "idle" && t.mode === "idle") flow.recheck();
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
    const stopped = estop.engaged;
    // Engaged, the scan is over whatever the telemetry still says: no tracking, no moving, the
    // progress frozen where it was.
    const running = !stopped && t !== null && isRunning(t.mode);
    if (view.scanning !== running) {
      view.scanning = running;
      view.invalidate(); // the overlay changes with the next frame otherwise
    }
    renderMode();
    const contactEl = $("contact");
    const c = running && t?.contact_state ? t.contact_state : 0;
    contactEl.dataset.contact = String(c);
    contactEl.textContent = c ? CONTACT_NAMES[c] : "—";
    const bar = $("progress-bar");
    const text = $("progress-text");
    const why = $("why");
    if (stopped) {
      // Frozen: the bar and the count stay where the click found them.
      text.dataset.frozen = "true";
      why.dataset.still = "E-stop engaged";
      why.textContent = `not moving: E-stop engaged${estop.confirmed ? "" : " (sent)"}: reset it to scan again`;
      updateButtons();
      return;
    }
    text.dataset.frozen = "false";
    if (!t) return;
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
    why.dataset.still = t.why_still ?? "";
    why.textContent = t.why_still ? `not moving: ${t.why_still}` : running ? "moving" : t.mode === "homing" ? "moving home" : "—";
    updateButtons();
  };

  // The mode badge, from the newest telemetry: rendered with the buttons too, so that Start is
  // never enabled beside a badge that still says fault (the telemetry's render waits for a frame).
  const renderMode = () => {
    const t = state.telemetry;
    const stopped = estop.engaged;
    const modeEl = $("mode");
    const mode = shownMode(t, estop);
    if (modeEl.dataset.mode !== mode) modeEl.dataset.mode = mode;
    modeEl.textContent = stopped ? "E-stop" : mode;
    modeEl.title = stopped ? "E-stop engaged" : t?.scan_reason ? String(t.scan_reason) : "";
  };

  const updateButtons = () => {
    renderMode();
    const t = state.telemetry;
    const mode = t?.mode ?? "idle";
    const running = !estop.engaged && isRunning(mode);
    const alive = t?.bridge_alive ?? false;
    const stopped = estop.engaged || Boolean(t?.estop_engaged);
    const latched = latchedCodes(t?.fault_latched);
    const set = (id: string, enabled: boolean) => (($(id) as HTMLButtonElement).disabled = !enabled || state.busy);
    const operator = me.role !== "viewer";
    // Start: only once the scan is final, the E-stop reset, nothing latched and the path checked.
    const why = startBlocked(t, estop, operator, flow.blocked());
    const start = $<HTMLButtonElement>("btn-start");
    set("btn-start", why === null);
    start.dataset.reason = why ?? "";
    start.title = why ?? (flow.committed ? "scan the path on the tissue" : "scan the drawn path");
    set("btn-pause", running && mode !== "paused");
    set("btn-resume", operator && mode === "paused" && !stopped);
    set("btn-abort", operator && running);
    set("btn-home", operator && !running && mode !== "homing" && alive && !stopped && !latched.length);
    $("btn-estop-reset").hidden = !stopped;
    const ack = $("btn-ack") as HTMLButtonElement;
    ack.hidden = !latched.length || running;
    ack.disabled = !operator || state.busy;
    ack.textContent = latched.length ? `Acknowledge ${latched.join(", ")}` : "Acknowledge fault";
    document.body.dataset.latched = latched.join(",");
    document.body.dataset.estop = String(stopped);
    for (const id of ["btn-undo", "btn-clear", ...tools.map((b) => b.id)]) ($(id) as HTMLButtonElement).disabled = running;
    drawAgain.hidden = !flow.committed || !operator;
    // One slot for the two (the same width, style.css): the toolbar never re-wraps, so the image
    // stays where it is under the pointer when a drawing replaces the path on the tissue.
    $("btn-clear").hidden = !drawAgain.hidden;
    drawAgain.disabled = running || state.busy;
  };

  // The browser's own frame rates, twice a second.
  window.setInterval(() => {
    const fps = view.fps();
    const el = $("fps");
    el.dataset.fps = fps.toFixed(1);
    // Drawn / sent: short enough for the endoscope card's header to stay on one line at 1280.
    el.textContent = `${fps.toFixed(1)} / ${status.camera_rate_hz.toFixed(0)} fps`;
    $("bscan-fps").textContent = `${bscans.fps().toFixed(1)} / ${status.oct_rate_hz.toFixed(0)} fps`;
  }, 500);

  // A path set before (this page's earlier life, another console, the API) lives on the tissue:
  // shown where it lies now, checked from here, scanned by Start; Draw again replaces it.
  updateButtons();
  void flow.load(status.path_set);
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
