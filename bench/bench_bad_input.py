"""Benchmark of bad input over a real socket: how fast the service refuses it.

    .venv/bin/python bench/bench_bad_input.py [--trials 20] [--json out.json]

An ``octscan demo`` (its uvicorn on loopback, its twin). Each kind of request below is sent
``--trials`` times over HTTP/1.1 (one connection, httpx), timed from before the request is
written to the end of the response, and its status checked:

- ``path_3_points``: a valid 3-point path (200), the **baseline**;
- ``path_100k_points``: 100 000 points (the issue's case; 422, refused by its length);
- ``path_nan``: a point with NaN (422), ``path_nested``: JSON nested 100 000 deep (400),
  ``body_5mb``: a body over ``service.max_body_bytes`` (413, refused before it is read).

Reported per kind: median, p99, max [ms] and the ratio of medians to the baseline. Target: the
100 000-point path refused with 422 within 100 ms (p99). Exit status 1 if missed, or if any
answer is not the expected status.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_service import _auth, _free_port, start_demo, stop_demo  # noqa: E402

TARGET_MS = 100.0


def _bodies() -> dict[str, tuple[bytes, int]]:
    rng = np.random.default_rng(0)
    many = (rng.uniform(0, 1, (100_000, 2)) * [640, 480]).round(2).tolist()
    return {
        "path_3_points": (
            json.dumps({"image_points": [[200, 300], [320, 200], [450, 280]]}).encode(),
            200,
        ),  # fmt: skip
        "path_100k_points": (json.dumps({"image_points": many}).encode(), 422),
        "path_nan": (b'{"image_points": [[200, 300], [NaN, 200]]}', 422),
        "path_nested": (b'{"image_points": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", 400),
        "body_5mb": (b'{"image_points": [' + b"[1, 2], " * 650_000 + b"[1, 2]]}", 413),
    }


def bench(trials: int) -> dict[str, Any]:
    port = _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-bad-"))
    demo, api, log = start_demo(tmp, port, "--set", "service.viser_port=0")
    results: dict[str, Any] = {}
    try:
        api.take_control()
        headers = _auth() | {"content-type": "application/json"}
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30.0) as http:
            for name, (body, expected) in _bodies().items():
                times_ms, statuses = [], []
                for _ in range(trials):
                    t0 = time.perf_counter()
                    r = http.post("/api/path", content=body, headers=headers)
                    times_ms.append((time.perf_counter() - t0) * 1e3)
                    statuses.append(r.status_code)
                    detail = r.json().get("detail") if r.status_code >= 400 else None
                v = np.asarray(times_ms)
                results[name] = {
                    "bytes": len(body),
                    "expected": expected,
                    "statuses": sorted(set(statuses)),
                    "median_ms": round(float(np.median(v)), 1),
                    "p99_ms": round(float(np.percentile(v, 99)), 1),
                    "max_ms": round(float(v.max()), 1),
                    "detail": str(detail)[:160] if detail is not None else None,
                }
    finally:
        api.release_control()
        stop_demo(demo)
        log.close()
    base = results["path_3_points"]["median_ms"]
    for r in results.values():
        r["ratio_to_baseline"] = round(r["median_ms"] / base, 1)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    results = bench(args.trials)
    print(json.dumps(results, indent=2))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    ok = all(r["statuses"] == [r["expected"]] for r in results.values())
    ok = ok and results["path_100k_points"]["p99_ms"] <= TARGET_MS
    print("targets met" if ok else "TARGET MISSED", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
