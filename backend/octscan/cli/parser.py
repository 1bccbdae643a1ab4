"""The ``octscan`` argument parser: every command, its flags and their checks."""

from __future__ import annotations

import argparse
from pathlib import Path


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


def _version() -> str:
    """The installed distribution's version (a wheel's, an editable checkout's)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("octscan")
    except PackageNotFoundError:  # run from a source tree that is not installed
        from octscan import __version__

        return __version__


def build_parser(description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="octscan", description=description)
    parser.add_argument("--version", action="version", version=f"octscan {_version()}")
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
