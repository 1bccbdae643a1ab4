"""The verified solver returns the exact optimum of eq. (6) on the controller's own QPs.

Thousands of QPs recorded in closed loop (psi = 0, 33, 62, 84 deg, several seeds, with and
without Algorithm 1's thresholds, a circle and an image polyline) are solved again by a fresh
:class:`VerifiedQpSolver` fed them in order (so osqp's warm start is exercised as in the loop),
and compared with quadprog, an exact active-set solver that shares no code with osqp or daqp.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from octscan.control.verified_solver import VerifiedQpSolver

MIN_INSTANCES = 2000
OBJ_REL = 1e-9
TASK_ABS = 1e-6
BOUND_TOL = 1e-9


def test_collected_enough_instances(closed_loop_runs):
    n = sum(len(run.steps) for run in closed_loop_runs)
    assert n >= MIN_INSTANCES, f"only {n} closed-loop QPs collected"


def compare_with_exact(runs, exact_qp) -> tuple[Counter, Counter, Counter, list[str]]:
    """Replay each run's QPs through a fresh solver; (outcomes, worst errors, active, failures)."""
    counts = Counter()
    worst = Counter()
    active = Counter()
    failures: list[str] = []

    def check(name: str, value: float, tol: float, where: str) -> None:
        worst[name] = max(worst[name], value)
        if not value <= tol:  # also catches NaN
            failures.append(f"{where}: {name} = {value:.3e} > {tol:.0e}")

    for run in runs:
        sc = run.scenario
        solver = VerifiedQpSolver(sc.osqp, sc.tolerances)
        for i, rec in enumerate(run.steps):
            p, obs, model = rec.problem, rec.obs, rec.obs.model
            where = f"{' '.join(run.overrides)} step {i}"
            sol = solver.solve(p)
            counts[sol.source] += 1
            dq = sol.dq
            x_ref, f_ref = exact_qp(p)

            # Replaying the sequence reproduces what the controller applied in the loop.
            check("replay |dq - dq_loop|", float(np.max(np.abs(dq - rec.dq_applied))), 1e-12, where)

            # Objective of eq. (6). f(0) = 0, so f_ref <= 0 whenever holding still is feasible;
            # near-zero optima are compared absolutely at 1e-9 (max(1, |f_ref|)), the rest
            # relatively. No constant is needed: the pure relative bound holds on its own.
            f = p.objective(dq)
            check("objective", abs(f - f_ref) / max(1.0, abs(f_ref)), OBJ_REL, where)
            check("f - f_ref (optimality)", f - f_ref, OBJ_REL * max(1.0, abs(f_ref)), where)

            # The paper's task-space outcomes of the step, in their own units.
            d = dq - x_ref
            check("image J dq [px]", float(np.max(np.abs(model.J @ d))), TASK_ABS, where)
            check("orientation J_d dq", float(np.max(np.abs(model.J_d @ d[:2]))), TASK_ABS, where)
            check("depth m'J_r dq [mm]", abs(float(obs.m @ model.J_r @ d)), TASK_ABS, where)
            check(
                "visibility J_m,ins dq_ins [px]",
                float(np.max(np.abs(p.A[:2] @ d))),
                TASK_ABS,
                where,
            )
            m_scale = max(1.0, float(np.max(np.abs(p.M @ x_ref))))
            check("M dq (relative)", float(np.max(np.abs(p.M @ d))) / m_scale, TASK_ABS, where)

            # Constraints (20) and (8): never violated; the box exactly.
            ax = p.A @ dq
            violation = float(np.max(np.maximum(ax - p.u, p.l - ax)))
            check("bound violation", violation, BOUND_TOL, where)
            box_out = np.maximum(dq - p.box_upper, p.box_lower - dq)
            check("box violation (exact)", max(0.0, float(np.max(box_out))), 0.0, where)

            # Which constraints bind at the exact optimum (coverage of the comparison).
            ax_ref = p.A @ x_ref
            at_bound = (p.u - ax_ref <= 1e-9 * (1.0 + np.abs(p.u))) | (
                ax_ref - p.l <= 1e-9 * (1.0 + np.abs(p.l))
            )
            active["visibility"] += bool(at_bound[:2].any())
            active["box"] += bool(at_bound[2:].any())
            active["none"] += bool(not at_bound.any())
    return counts, worst, active, failures


def test_verified_solutions_match_exact_reference(closed_loop_runs, exact_qp, report):
    counts, worst, active, failures = compare_with_exact(closed_loop_runs, exact_qp)
    n = sum(counts.values())
    report(
        f"closed-loop QPs vs quadprog: {n} instances; osqp+polish {counts['osqp']}, "
        f"exact fallback {counts['exact']}, held {counts['hold']}; active at the optimum: "
        f"visibility {active['visibility']}, box {active['box']}, none {active['none']}"
    )
    report("  worst: " + ", ".join(f"{k} {v:.2e}" for k, v in worst.items()))
    assert not failures, f"{len(failures)} failures, first ones:\n" + "\n".join(failures[:20])
    assert n >= MIN_INSTANCES
    assert counts["hold"] == 0, "a feasible QP was held instead of solved"
    assert counts["osqp"] + counts["exact"] == n
    # The comparison covers the interesting cases, not only interior optima.
    assert active["visibility"] > 0 and active["box"] > 0 and active["none"] > 0, active


def test_heavier_image_weight_is_solved_exactly_without_holds(record_scan, exact_qp, report):
    # chi_i = 100 still satisfies Section IV-H (chi_a < chi_c << chi_i) but makes M worse
    # conditioned (cond ~2.5e11 against ~5e9 with the defaults).
    run = record_scan(("control.weights.image=100",), max_steps=220)
    counts, worst, _, failures = compare_with_exact([run], exact_qp)
    report(
        f"chi_i = 100: {sum(counts.values())} QPs; osqp+polish {counts['osqp']}, "
        f"exact fallback {counts['exact']}, held {counts['hold']}"
    )
    assert counts["hold"] == 0, f"{counts['hold']} feasible QPs held: the scan stalls"
    assert not failures, f"{len(failures)} failures, first ones:\n" + "\n".join(failures[:10])
