"""The ``octscan`` command line: headless scans, Table I, configuration.

    octscan sim run    [--config FILE] [--set KEY=VALUE ...] [--out DIR]
    octscan sim table1 [--config FILE] [--set KEY=VALUE ...] [--out DIR] [--seeds N]
                       [--tissues rigid,penetrable]
    octscan config show [--config FILE] [--set KEY=VALUE ...]
    octscan bridge-sim [--config FILE] [--set KEY=VALUE ...] [--lockstep] [--endpoint E]
                       [--duration S]
    octscan twin samples --out DIR
    octscan perception samples --out DIR [--step N]
    octscan serve [--config FILE] [--set KEY=VALUE ...] [--host H] [--port P]
    octscan demo  [--config FILE] [--set KEY=VALUE ...] [--port P]
    octscan scan --path FILE [--server URL] [--wait]
    octscan home [--server URL] [--no-wait]
    octscan replay FILE [--set KEY=VALUE ...] [--tol X] [--json OUT]

A problem with the input prints one line ``octscan: error: ...`` on stderr and exits with 2;
a scan that runs prints its metrics as one JSON object, the last line on stdout. ``octscan scan
--wait`` exits 0 only when the path is done (1 when it stalled, faulted or was aborted), and
prints its progress on stderr while it waits; ``octscan home`` exits 0 once the robot is back at
``robot.q_initial``, 1 when the motion stopped before.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path
from typing import Any

from octscan.config import Config, load_config
from octscan.errors import OctscanError
from octscan.heap import limit_arenas

EXIT_USAGE = 2
PROGRESS_EVERY_S = 1.0
"""How often ``scan --wait`` and ``home`` print their progress on stderr."""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _port(text: str) -> int:
    value = _positive_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"must be a TCP port <= 65535, got {value}")
    return value


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", type=Path, default=None, help="YAML config (default: configs/default.yaml)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key by its dotted name; VALUE is YAML (repeatable)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="octscan", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="headless scans on the kinematic simulation")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    run = sim_sub.add_parser("run", help="one closed-loop scan; prints its metrics as JSON")
    _add_config_args(run)
    run.add_argument(
        "--out", type=Path, default=None, help="write metrics, timeline and figures here"
    )
    t1 = sim_sub.add_parser("table1", help="reproduce Table I (psi = 0, 33, 62, 84 deg)")
    _add_config_args(t1)
    t1.add_argument("--out", type=Path, default=None, help="write table1.json and table1.md here")
    t1.add_argument("--seeds", type=int, default=10, help="seeds per row (default 10)")
    t1.add_argument(
        "--tissues",
        default=None,
        help="comma-separated sim.tissue values to take the table for, e.g. rigid,penetrable "
        "(default: the config's)",
    )

    bridge = sub.add_parser(
        "bridge-sim", help="the digital-twin robot bridge over zenoh (runs until interrupted)"
    )
    _add_config_args(bridge)
    bridge.add_argument(
        "--lockstep", action="store_true", help="simulated time advanced by the client (sim/step)"
    )
    bridge.add_argument(
        "--endpoint", default=None, help="zenoh endpoint to listen on (default: bridge.endpoint)"
    )
    bridge.add_argument(
        "--duration", type=float, default=None, metavar="S", help="exit after S seconds"
    )
    twin = sub.add_parser("twin", help="the digital twin's images")
    twin_sub = twin.add_subparsers(dest="twin_command", required=True)
    samples = twin_sub.add_parser(
        "samples", help="write sample endoscope frames and B-scans (PNG) of the default scene"
    )
    samples.add_argument("--out", type=Path, required=True, help="directory for the PNGs")
    perception = sub.add_parser("perception", help="perception from the twin's images")
    perception_sub = perception.add_subparsers(dest="perception_command", required=True)
    psamples = perception_sub.add_parser(
        "samples", help="pictures (PNG) of what perception sees in the middle of a scan (Fig. 5)"
    )
    psamples.add_argument("--out", type=Path, required=True, help="directory for the PNGs")
    psamples.add_argument(
        "--step", type=_positive_int, default=120, help="the scan step to draw (default 120)"
    )

    controller = sub.add_parser(
        "controller", help="the real-time process: the control loop, its supervisor, the recorder"
    )
    _add_config_args(controller)
    serve = sub.add_parser(
        "serve", help="the web process (REST, streams, console, 3D view) of one controller"
    )
    _add_config_args(serve)
    serve.add_argument("--host", default=None, help="listen here (default: service.host)")
    serve.add_argument("--port", type=_port, default=None, help="default: service.port")
    demo = sub.add_parser("demo", help="the digital twin, the controller and the web process")
    _add_config_args(demo)
    demo.add_argument("--port", type=_port, default=None, help="default: service.port")
    scan = sub.add_parser("scan", help="a scripted scan through the service's API")
    scan.add_argument("--path", type=Path, required=True,
                      help='JSON file: {"image_points": [[u, v], ...], "visibility_rect_px": '
                           "[u_min, v_min, u_max, v_max] (optional)}")  # fmt: skip
    scan.add_argument("--server", default="http://127.0.0.1:8000", help="the service's URL")
    scan.add_argument(
        "--token",
        default=None,
        help="bearer token (default: $OCTSCAN_TOKEN, or the one `octscan demo` "
        "stored in ~/.config/octscan/token)",
    )
    scan.add_argument(
        "--takeover", action="store_true", help="take the control lease from whoever holds it"
    )
    scan.add_argument(
        "--acknowledge",
        action="store_true",
        help="acknowledge latched faults (a lost bridge, a command timeout) before "
        "starting: only once you know why the robot stopped",
    )
    scan.add_argument("--wait", action="store_true",
                      help="wait for the end (progress on stderr) and print the metrics JSON "
                           "last; exit 1 unless the path is done")  # fmt: skip
    home = sub.add_parser(
        "home", help="back to robot.q_initial: lift off the tissue, then return (after a stall)"
    )
    home.add_argument("--server", default="http://127.0.0.1:8000", help="the service's URL")
    home.add_argument("--token", default=None,
                      help="bearer token (default: $OCTSCAN_TOKEN, or the demo's)")  # fmt: skip
    home.add_argument(
        "--takeover", action="store_true", help="take the control lease from whoever holds it"
    )
    home.add_argument("--no-wait", action="store_true",
                      help="return once the motion has started, not once it has ended")  # fmt: skip

    token = sub.add_parser("token", help="the service's access tokens")
    token_sub = token.add_subparsers(dest="token_command", required=True)
    token_add = token_sub.add_parser("add", help="make a token and print it (once)")
    _add_config_args(token_add)
    token_add.add_argument("name", help="who holds it (shown in the lease and the log)")
    token_add.add_argument("--role", choices=["viewer", "operator", "admin"], default="viewer")
    replay = sub.add_parser(
        "replay", help="re-run a recorded scan through the controller; report where it differs"
    )
    replay.add_argument("file", type=Path, help="a scan's scan.mcap")
    replay.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="change the recorded config, e.g. a gain",
    )  # fmt: skip
    replay.add_argument("--tol", type=float, default=1e-9,
                        help="a joint differs beyond this [rad, mm] (default 1e-9)")  # fmt: skip
    replay.add_argument("--json", type=Path, default=None, help="write the full report here")

    cfg = sub.add_parser("config", help="configuration")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True)
    show = cfg_sub.add_parser("show", help="print the resolved configuration as JSON")
    _add_config_args(show)
    return parser


def _freeze_heap() -> None:
    """Keep the garbage collector's passes short during the control loop.

    Everything allocated so far (modules, the scenario) is moved out of its reach.
    """
    gc.collect()
    gc.freeze()


def _print_json_last(data: dict[str, Any]) -> None:
    try:
        sys.stdout.write(json.dumps(data) + "\n")
        sys.stdout.flush()
    except BrokenPipeError:  # e.g. piped into `head`: the reader is gone, nothing to report
        sys.stderr.close()


def _cmd_sim_run(args: argparse.Namespace) -> int:
    from octscan.scan.metrics import scan_metrics
    from octscan.scan.scenario import build_scenario
    from octscan.sim.runner import run_scan

    config = load_config(args.config, args.overrides)
    scenario = build_scenario(config)
    _freeze_heap()
    result = run_scan(scenario)
    metrics = scan_metrics(result)
    if args.out is not None:
        from octscan.sim.outputs import write_scan_outputs

        for path in write_scan_outputs(result, metrics, args.out):
            print(f"wrote {path}", file=sys.stderr)
    _print_json_last(metrics)
    return 0


TISSUES = ("rigid", "penetrable", "compliant")


def _tissues(text: str | None, default: str) -> list[str]:
    """--tissues: the sim.tissue values named, in order, without repeats."""
    if text is None:
        return [default]
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in names if t not in TISSUES]
    if not names or bad:
        raise OctscanError(
            f"--tissues: {', '.join(bad) or 'empty'}: expected a comma-separated list of "
            + ", ".join(TISSUES)
        )
    return list(dict.fromkeys(names))


def _cmd_sim_table1(args: argparse.Namespace) -> int:
    from octscan.sim.outputs import write_json
    from octscan.sim.table1 import table1_rows, tissues_markdown

    if args.seeds < 1:
        raise OctscanError("--seeds: must be >= 1")
    config = load_config(args.config, args.overrides)
    tissues = _tissues(args.tissues, config.sim.tissue)
    _freeze_heap()
    rows = [row for tissue in tissues for row in table1_rows(config, args.seeds, tissue)]
    markdown = tissues_markdown(rows)
    try:
        print(markdown)
    except BrokenPipeError:
        return 0
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_json(rows, args.out / "table1.json")
        (args.out / "table1.md").write_text(markdown + "\n")
        print(f"wrote {args.out / 'table1.json'}", file=sys.stderr)
    _print_json_last({"rows": rows})
    return 0


def _cmd_bridge_sim(args: argparse.Namespace) -> int:
    import time

    from octscan.realtime import TWIN_NICE, set_process_nice
    from octscan.twin.bridge_sim import BridgeSim

    overrides = list(args.overrides)
    if args.lockstep:
        overrides.append("twin.time_mode=lockstep")
    if args.endpoint is not None:
        overrides.append(f"bridge.endpoint={json.dumps(args.endpoint)}")
    if args.duration is not None and not args.duration > 0:
        raise OctscanError("--duration: must be > 0 seconds")
    config = load_config(args.config, overrides)
    priority = "as started"
    if config.twin.time_mode == "realtime":
        # Before zenoh's threads start: they inherit it (octscan.realtime.TWIN_NICE).
        priority = set_process_nice(TWIN_NICE)
    from octscan.processes import StopSignals

    stop = StopSignals()

    def log(line: str) -> None:
        print(f"octscan bridge-sim: {line}", file=sys.stderr, flush=True)

    bridge = BridgeSim(config, log=log, realtime_threads=True)
    where = config.bridge.zenoh_config or config.bridge.endpoint
    _freeze_heap()
    bridge.start()
    if bridge.realtime_threads is not None:
        bridge.realtime_threads.raise_new(time.monotonic())
        priority += f", {bridge.realtime_threads.describe()}"
    log(f"robot '{config.bridge.robot_id}' on {where}, {bridge.time_mode}, {priority}")
    try:
        stop.wait(args.duration)
    finally:
        bridge.stop()
        log("stopped")
    return 0


def _cmd_twin_samples(args: argparse.Namespace) -> int:
    from octscan.twin.samples import write_twin_samples

    for path in write_twin_samples(args.out):
        print(f"wrote {path}", file=sys.stderr)
    return 0


def _cmd_perception_samples(args: argparse.Namespace) -> int:
    from octscan.sim.perception_samples import write_perception_samples

    written = write_perception_samples(args.out, args.step)
    if not written:
        print(f"octscan: error: the scan ended before step {args.step}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}", file=sys.stderr)
    return 0


def _check_port_free(host: str, port: int, key: str) -> None:
    """Fail with one line before anything starts if ``host:port`` cannot be listened on."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise OctscanError(f"{key}: cannot listen on {host}:{port} ({exc.strerror})") from None


def _serve(config: Config, local_user_token: bool = False) -> int:
    """Run the service until interrupted.

    ``local_user_token`` (``octscan demo``): make sure the local user has an operator token
    (:func:`octscan.service.access.ensure_user_token`); a new one is printed once.
    """
    from octscan.service.access import TokenStore, ensure_user_token
    from octscan.service.app import tokens_path
    from octscan.service.assembly import remote_web

    s = config.service
    _check_port_free(s.host, s.port, "service.port")
    if s.viser_port > 0:
        _check_port_free("127.0.0.1", s.viser_port, "service.viser_port")
    store = None
    token, created = None, False
    if s.auth.enabled:
        store = TokenStore(tokens_path(s.auth.tokens_file))
        if local_user_token:
            token, created = ensure_user_token(store)
        if len(store) == 0:
            print(f"octscan serve: no tokens in {store.path}: nobody can use the service until "
                  "one is made (`octscan token add NAME --role operator`)",
                  file=sys.stderr, flush=True)  # fmt: skip
    try:
        with remote_web(config) as runtime:
            _freeze_heap()  # the scenario, the models, the modules: out of the collector's passes
            return _serve_web(config, runtime, store, token, created)
    except OSError as exc:
        raise OctscanError(f"cannot start the service: {exc}") from exc


def _serve_web(config: Config, runtime: Any, store: Any, token: str | None, created: bool) -> int:
    import threading
    import time

    import uvicorn

    from octscan.realtime import WEB_FIFO_PRIORITY, WEB_ORDINARY_THREADS, RealtimeThreads
    from octscan.service.access import user_token_file
    from octscan.service.app import create_app

    s = config.service
    scene = updater = None
    stop_raising = threading.Event()
    try:
        viser_url = None
        if s.viser_port > 0:
            import cv2

            from octscan.twin.simulator import bscan_settings
            from octscan.viz.scene3d import Scene3D
            from octscan.viz.scene_updater import SceneUpdater
            from octscan.world.tissue_board import BoardSpec

            b = config.perception.board
            board = BoardSpec(b.squares_x, b.squares_y, b.square_mm, b.marker_mm,
                              getattr(cv2.aruco, b.dictionary))  # fmt: skip
            # On loopback whatever service.host says: browsers reach it through the web
            # process's /viewer/, behind the token and the Origin check (viewer_proxy).
            scene = Scene3D(runtime.base.model, runtime.base.plane, host="127.0.0.1",
                            port=s.viser_port, board=board,
                            bscan_settings=bscan_settings(config))  # fmt: skip
            updater = SceneUpdater(scene)
            runtime.scene_listeners.append(updater.publish)
            viser_url = scene.url
        app = create_app(runtime, viser_url=viser_url, tokens=store)
        url = f"http://{s.host}:{s.port}"
        where = config.bridge.zenoh_config or config.bridge.endpoint
        robot = config.bridge.robot_id
        from octscan.service.app import console_dir

        built = (console_dir(s.console_dir) / "index.html").is_file()
        console = f"console {url}/" if built else "console not built (scripts/demo.sh builds it)"
        if built and created:
            # The token, once: in the link's fragment (the browser never sends it to a server).
            console = f"console {url}/#token={token}"
            print(f"octscan serve: a new operator token for you, in the console link below "
                  f"(shown this once) and kept in {user_token_file()}, where the CLI and "
                  "octscan.client find it", file=sys.stderr, flush=True)  # fmt: skip
        elif built and token is not None:
            console += f"  (log in with the token in {user_token_file()})"
        print(f"octscan serve: {console}", file=sys.stderr, flush=True)
        # Its light threads at a real-time priority, below the controller's and the twin's
        # (octscan.realtime.WEB_FIFO_PRIORITY): an E-stop is answered with a browser beside it.
        # The thread pool of the synchronous handlers and the 3D view's updater stay ordinary.
        realtime = RealtimeThreads(every_s=0.5, priority=WEB_FIFO_PRIORITY,
                                   ordinary=WEB_ORDINARY_THREADS)  # fmt: skip
        realtime.raise_new(time.monotonic())
        realtime.keep_raising(stop_raising)
        line = f"{url}  (API: {url}/docs; robot '{robot}' on {where}; "
        line += f"recordings in {s.recordings_dir}"
        line += f"; 3D view {url}/viewer/ (viser on {viser_url})" if viser_url else ""
        line += f"; {realtime.describe()})"
        print(f"octscan serve: {line}", file=sys.stderr, flush=True)
        # No per-message deflate: the frames are JPEGs already, and compressing them again for
        # every viewer took most of the event loop's time with five viewers (bench_service).
        server = uvicorn.Server(
            uvicorn.Config(
                app,
                host=s.host,
                port=s.port,
                log_level="warning",
                ws_per_message_deflate=False,
                ws_max_size=s.max_ws_message_bytes,
                # Stop within seconds on SIGTERM even with consoles still connected (their
                # streams never end by themselves): `octscan demo` then stops its children.
                timeout_graceful_shutdown=2,
            )  # fmt: skip
        )
        server.run()
        if not server.started:
            raise OctscanError(f"cannot listen on {s.host}:{s.port} (in use?)")
    except OSError as exc:
        raise OctscanError(f"cannot start the service: {exc}") from exc
    finally:
        stop_raising.set()
        if updater is not None:
            updater.close()
        if scene is not None:
            scene.close()
    return 0


def _service_overrides(args: argparse.Namespace) -> list[str]:
    overrides = list(args.overrides)
    if getattr(args, "host", None) is not None:
        overrides.append(f"service.host={json.dumps(args.host)}")
    if args.port is not None:
        overrides.append(f"service.port={args.port}")
    return overrides


def _cmd_serve(args: argparse.Namespace) -> int:
    return _serve(load_config(args.config, _service_overrides(args)))


def _cmd_controller(args: argparse.Namespace) -> int:
    from octscan.controller.process import run_controller

    return run_controller(load_config(args.config, args.overrides))


def _cmd_demo(args: argparse.Namespace) -> int:
    """The twin, the controller and the web process, each a process (the web one is this)."""
    import shutil
    import tempfile

    from octscan.bridge.pki import make_run_pki
    from octscan.controller.process import ControllerProcess
    from octscan.processes import free_loopback_port
    from octscan.sim.bridge_plant import BridgeProcess

    config = load_config(args.config, _service_overrides(args))
    # An authenticated bus, also on one machine: every zenoh link TLS with client certificates
    # of a CA made for this run (octscan.bridge.pki); a session without one connects nowhere.
    tls_dir = make_run_pki(tempfile.mkdtemp(prefix="octscan-demo-tls-"))
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    bridge_cfg = config.bridge.model_copy(
        update={"endpoint": endpoint, "zenoh_config": "", "tls_dir": str(tls_dir)}
    )
    controller_endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    controller_cfg = config.controller.model_copy(update={"endpoint": controller_endpoint})
    twin_cfg = config.twin.model_copy(update={"time_mode": "realtime"})
    config = config.model_copy(
        update={"bridge": bridge_cfg, "twin": twin_cfg, "controller": controller_cfg}
    )
    bridge = BridgeProcess(config.model_dump(mode="json"))
    # The certificates' directory is the user's own (0700): a tool of the same user (a bench, a
    # test) may join the run's bus with them, as that user could anyway.
    print(f"octscan demo: the digital twin on {endpoint} (this run's certificates in {tls_dir})",
          file=sys.stderr, flush=True)  # fmt: skip
    controller = None
    try:
        controller = ControllerProcess(config)
        print(f"octscan demo: the controller on {controller_endpoint}", file=sys.stderr,
              flush=True)  # fmt: skip
        return _serve(config, local_user_token=True)
    finally:
        # Both told to stop at once, then waited for (the controller ends its scan and closes
        # its recording; the twin holds).
        for child in (controller, bridge):
            if child is not None:
                child.terminate()
        if controller is not None:
            controller.close()
        bridge.close()
        shutil.rmtree(tls_dir, ignore_errors=True)


def _read_path_file(path: Path) -> tuple[list[list[float]], list[float] | None]:
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise OctscanError(f"--path {path}: cannot read it ({exc.strerror})") from None
    except ValueError as exc:
        raise OctscanError(f"--path {path}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise OctscanError(f'--path {path}: must be an object {{"image_points": [[u, v], ...]}}')
    unknown = set(data) - {"image_points", "visibility_rect_px"}
    if unknown:
        raise OctscanError(f"--path {path}: unknown key(s) {', '.join(sorted(unknown))}")
    points = data.get("image_points")
    if not isinstance(points, list) or not points:
        raise OctscanError(f"--path {path}: image_points must be a non-empty list of [u, v]")
    for i, p in enumerate(points):
        if not (
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(x, int | float) and not isinstance(x, bool) for x in p)
        ):
            raise OctscanError(f"--path {path}: image_points[{i}] must be [u, v] numbers")
    rect = data.get("visibility_rect_px")
    if rect is not None and not (
        isinstance(rect, list) and len(rect) == 4 and all(isinstance(x, int | float) for x in rect)
    ):
        raise OctscanError(
            f"--path {path}: visibility_rect_px must be [u_min, v_min, u_max, v_max]"
        )
    return points, rect


def _cmd_token_add(args: argparse.Namespace) -> int:
    from octscan.service.access import Role, TokenStore
    from octscan.service.app import tokens_path

    config = load_config(args.config, args.overrides)
    store = TokenStore(tokens_path(config.service.auth.tokens_file))
    token = store.add(args.name, Role.parse(args.role))
    print(f"octscan token: {args.role} token for {args.name!r} added to {store.path}",
          file=sys.stderr)  # fmt: skip
    print(token)
    return 0


def _cmd_scan(args: argparse.Namespace) -> int:
    from octscan.client import OctscanClient

    points, rect = _read_path_file(args.path)
    with OctscanClient(args.server, token=args.token) as api:
        api.wait_for_bridge(timeout_s=30.0)
        api.take_control(takeover=args.takeover)
        if args.acknowledge and api.status().get("fault_latched"):
            cleared = api.acknowledge_faults()["cleared"]
            print(f"octscan scan: acknowledged {', '.join(cleared)}", file=sys.stderr, flush=True)
        api.set_path(image_points=points, visibility_rect_px=rect)
        scan = api.start()
        print(f"octscan scan: {scan['id']} started", file=sys.stderr, flush=True)
        if not args.wait:
            _print_json_last(scan)
            return 0
        final = api.wait(scan["id"], on_progress=_Progress("octscan scan", _scan_progress))
        api.release_control()
        state, reason = final["state"], final["reason"]
        said = reason if reason.startswith(f"{state}:") else f"{state}: {reason}"
        print(f"octscan scan: {scan['id']} {said}", file=sys.stderr)
        metrics = api.metrics(scan["id"]) if final["steps"] > 0 else {}
        _print_json_last(metrics | {"scan_id": scan["id"], "state": final["state"]})
        return 0 if final["state"] == "done" else 1


class _Progress:
    """Prints one line of progress on stderr at most every PROGRESS_EVERY_S."""

    def __init__(self, prefix: str, words: Any) -> None:
        self.prefix, self.words = prefix, words
        self.start = self.last = time.monotonic()

    def __call__(self, data: dict[str, Any]) -> None:
        now = time.monotonic()
        if now - self.last >= PROGRESS_EVERY_S:
            self.last = now
            line = f"{self.prefix}: {self.words(data)}, {now - self.start:.0f} s"
            print(line, file=sys.stderr, flush=True)


def _scan_progress(summary: dict[str, Any]) -> str:
    n = int(summary.get("path_points") or 0)
    k = int(summary.get("k") or 0)
    share = f" ({k / n:.0%} of the path)" if n else ""
    return f"{summary['id']} {summary['state']}, k {k}/{n}{share}, {summary.get('steps', 0)} steps"


def _home_progress(home: dict[str, Any]) -> str:
    left = home.get("steps_left")
    return f"{home['state']}, {home['steps']} steps" + ("" if left is None else f", {left} left")


def _cmd_home(args: argparse.Namespace) -> int:
    from octscan.client import OctscanClient

    with OctscanClient(args.server, token=args.token) as api:
        api.take_control(takeover=args.takeover)
        home = api.home()
        print("octscan home: going home (lift off the tissue, then to robot.q_initial)",
              file=sys.stderr, flush=True)  # fmt: skip
        if args.no_wait:
            _print_json_last(home)
            return 0
        home = api.wait_home(on_progress=_Progress("octscan home", _home_progress))
        api.release_control()
        print(f"octscan home: {home['state']}: {home['reason']}", file=sys.stderr)
        _print_json_last(home)
        return 0 if home["state"] == "done" else 1


def _cmd_replay(args: argparse.Namespace) -> int:
    from octscan.service.replay import replay_recording

    report = replay_recording(args.file, args.overrides, args.tol)
    print(report.summary(), file=sys.stderr)
    if args.json is not None:
        report.write_json(args.json)
        print(f"wrote {args.json}", file=sys.stderr)
    _print_json_last({k: v for k, v in report.to_dict().items() if k != "per_step"})
    return 0


def _cmd_config_show(args: argparse.Namespace) -> int:
    config: Config = load_config(args.config, args.overrides)
    print(json.dumps(config.model_dump(mode="json"), indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``octscan`` console script."""
    limit_arenas()  # before the command's threads (octscan.heap: what a long run keeps)
    args = _parser().parse_args(argv)
    handlers = {
        ("sim", "run"): _cmd_sim_run,
        ("sim", "table1"): _cmd_sim_table1,
        ("config", "show"): _cmd_config_show,
        ("bridge-sim", "None"): _cmd_bridge_sim,
        ("twin", "samples"): _cmd_twin_samples,
        ("perception", "samples"): _cmd_perception_samples,
        ("controller", "None"): _cmd_controller,
        ("serve", "None"): _cmd_serve,
        ("demo", "None"): _cmd_demo,
        ("scan", "None"): _cmd_scan,
        ("home", "None"): _cmd_home,
        ("replay", "None"): _cmd_replay,
        ("token", "add"): _cmd_token_add,
    }
    sub = (
        getattr(args, "sim_command", None)
        or getattr(args, "config_command", None)
        or getattr(args, "twin_command", None)
        or getattr(args, "perception_command", None)
        or getattr(args, "token_command", None)
    )
    key = (str(args.command), str(sub))
    try:
        return handlers[key](args)
    except OctscanError as exc:
        print(f"octscan: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("octscan: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
