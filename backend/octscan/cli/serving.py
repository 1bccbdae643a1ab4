"""The commands that run octscan's processes: serve, controller, demo, token add."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from octscan.cli.common import freeze_heap
from octscan.config import Config, load_config
from octscan.errors import OctscanError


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
            freeze_heap()  # the scenario, the models, the modules: out of the collector's passes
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


def cmd_serve(args: argparse.Namespace) -> int:
    return _serve(load_config(args.config, _service_overrides(args)))


def cmd_controller(args: argparse.Namespace) -> int:
    from octscan.controller.process import run_controller

    return run_controller(load_config(args.config, args.overrides))


def cmd_demo(args: argparse.Namespace) -> int:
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


def cmd_token_add(args: argparse.Namespace) -> int:
    from octscan.service.access import Role, TokenStore
    from octscan.service.app import tokens_path

    config = load_config(args.config, args.overrides)
    store = TokenStore(tokens_path(config.service.auth.tokens_file))
    token = store.add(args.name, Role.parse(args.role))
    print(f"octscan token: {args.role} token for {args.name!r} added to {store.path}",
          file=sys.stderr)  # fmt: skip
    print(token)
    return 0
