"""The commands that drive a running service through its API: scan, home."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from octscan.cli.common import EXIT_NOT_DONE, PROGRESS_EVERY_S, print_json_last
from octscan.errors import OctscanError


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


def cmd_scan(args: argparse.Namespace) -> int:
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
            print_json_last(scan)
            return 0
        final = api.wait(scan["id"], on_progress=_Progress("octscan scan", _scan_progress))
        api.release_control()
        state, reason = final["state"], final["reason"]
        said = reason if reason.startswith(f"{state}:") else f"{state}: {reason}"
        print(f"octscan scan: {scan['id']} {said}", file=sys.stderr)
        metrics = api.metrics(scan["id"]) if final["steps"] > 0 else {}
        print_json_last(metrics | {"scan_id": scan["id"], "state": final["state"]})
        return 0 if final["state"] == "done" else EXIT_NOT_DONE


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


def cmd_home(args: argparse.Namespace) -> int:
    from octscan.client import OctscanClient

    with OctscanClient(args.server, token=args.token) as api:
        api.take_control(takeover=args.takeover)
        home = api.home()
        print("octscan home: going home (lift off the tissue, then to robot.q_initial)",
              file=sys.stderr, flush=True)  # fmt: skip
        if args.no_wait:
            print_json_last(home)
            return 0
        home = api.wait_home(on_progress=_Progress("octscan home", _home_progress))
        api.release_control()
        print(f"octscan home: {home['state']}: {home['reason']}", file=sys.stderr)
        print_json_last(home)
        return 0 if home["state"] == "done" else EXIT_NOT_DONE
