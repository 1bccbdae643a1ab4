"""Which points of the circle can the probe reach inside a visibility rectangle, and how.

    .venv/bin/python bench/bench_visibility_reach.py [--rect U0,V0,U1,V1] [--every N]

For each n-th point of the paper's circle: the configuration q of least camera travel |q_c|
with the lens on the point, n perpendicular to m, the lens inside the rectangle in the current
image (eq. 19 with N = 1) and q in its ranges, by SLSQP from a few starts (and the previous
point's answer). It prints the point's position at camera 0 and at that q, or INFEASIBLE.
This is an analysis (docs/interpretations.md, visibility), not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize

from octscan.config import load_config
from octscan.scan.scenario import build_scenario


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rect", default="40,40,480,440")
    ap.add_argument("--every", type=int, default=5)
    args = ap.parse_args()
    rect = [float(v) for v in args.rect.split(",")]
    sc = build_scenario(load_config(None, [f"control.visibility_rect_px=[{args.rect}]"]))
    model, m, lim = sc.model, sc.plane.m, sc.controller.limits
    bounds = list(zip(lim.q_min, lim.q_max, strict=True))
    starts = [
        np.asarray(sc.q_initial, float),
        np.array([0.0, 1.5, 75.0, -10.0, 0.0]),
        np.array([-1.0, 1.8, 78.0, -15.0, 5.0]),
        np.array([1.0, 1.5, 75.0, -5.0, -10.0]),
    ]
    previous = None
    for k in range(0, len(sc.path_axis_mm), args.every):
        p = sc.path_axis_mm[k]

        def inside(q: np.ndarray) -> np.ndarray:
            s = model.probe(q).s_ck_px
            return np.array([s[0] - rect[0], rect[2] - s[0], s[1] - rect[1], rect[3] - s[1]])

        cons = [
            {"type": "eq", "fun": lambda q, p=p: model.probe(q).t_c0_oct - p},
            {"type": "eq", "fun": lambda q: np.array([model.probe(q).n @ m])},
            {"type": "ineq", "fun": inside},
        ]
        best = None
        for start in starts + ([previous] if previous is not None else []):
            r = minimize(
                lambda q: q[3] ** 2 + q[4] ** 2,
                start,
                bounds=bounds,
                constraints=cons,
                method="SLSQP",
                options={"maxiter": 300},
            )
            ok = (
                np.abs(cons[0]["fun"](r.x)).max() < 1e-3
                and abs(cons[1]["fun"](r.x)[0]) < 1e-3
                and inside(r.x).min() > -1e-3
            )
            if ok and (best is None or r.fun < best.fun):
                best = r
        at_zero = sc.camera.project(p)
        if best is None:
            print(f"k {k:3d}  at camera 0 {at_zero.round(1)}  INFEASIBLE")
            continue
        previous = best.x
        s = model.probe(best.x).s_ck_px
        print(
            f"k {k:3d}  at camera 0 {at_zero.round(1)}  q {best.x.round(2)}  "
            f"|q_c| {np.hypot(*best.x[3:]):.1f} mm  lens {s.round(1)}"
        )


if __name__ == "__main__":
    main()
