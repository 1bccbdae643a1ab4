"""Issue 16 (7): the path check with the twin's model errors as its margin agrees with the twin.

The twin's true J_c is 1.15 times the model's, rotated by 5 degrees: its camera reaches past the
model's +-30 mm at the image's bottom edge, and the check on the ideal model calls the end of a
stroke there unreachable that the twin's run scans (docs/interpretations.md, the path check's
margin; the 10-path agreement is bench/bench_path_check_agreement.py's).
"""

from __future__ import annotations

from octscan.config import load_config
from octscan.scan.path_check import check_path, dry_run_tissue
from octscan.scan.scan_path import build_path, scan_scenario
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan
from octscan.world.model_errors import NO_MODEL_ERRORS

BOTTOM_EDGE_STROKE_PX = [[320.0, 472.0], [246.3, 465.0]]
"""A stroke along the bottom edge of the 640 x 480 frame, ending towards its left."""
WHOLE_FRAME = "control.visibility_rect_px=[0, 0, 639, 479]"
"""The stroke lies below the default rectangle's bottom edge (v = 440), whose points a scan
skips (eq. 20): here the whole frame is the rectangle, so that only the reach is tested."""


def test_the_margin_path_check_agrees_with_the_twin_where_the_ideal_check_does_not() -> None:
    base = build_scenario(load_config(None, ["perception.mode=images", WHOLE_FRAME]))
    scan = scan_scenario(base, build_path(base, BOTTOM_EDGE_STROKE_PX, base.q_initial, None))
    ideal = check_path(scan, errors=NO_MODEL_ERRORS)
    margin = check_path(scan)  # the configured errors: perception.mode images, the twin's
    run = run_scan(scan)  # the twin in process, through its images
    # The ideal model's camera range holds the stroke's end back...
    last = ideal.stretches[-1]
    assert not last.reachable and last.reason == "joint limit: q_x min, q_y max"
    assert last.last == len(scan.path_axis_mm) - 1 and last.first > 0
    # ...the twin scans the whole stroke, as the check with the margin predicts.
    assert run.done and run.stopped_by == ""
    assert margin.reachable_fraction == 1.0
    assert all(p.reachable for p in margin.per_point)


TOWARDS_BOTTOM_RIGHT_PX = [[464.6, 347.7], [519.7, 417.6], [602.4, 450.4]]
"""bench_path_check_agreement's path 2 of ``--seed 1``: from the start's probe (270, 269) px
the first point is ~200 px away; the path runs to the bottom edge of the rectangle (v = 440)."""


def test_in_images_mode_the_check_sees_the_probe_where_the_images_do() -> None:
    """The initial positioning presses the model's sheath ~18 mm into the rigid tissue.

    The rigid tissue moves the lens back onto the surface for the B-scans and the ground truth,
    but the images mode sees the kinematic pose (the twin draws the instrument there; the
    registration fits the kinematic model). The check's dry run, on a rigid tissue, called the
    whole path reachable; the twin's run reaches the first 18 points and stalls at the bottom
    edge. On the tissue as the images see it the check predicts just that.

    The push is the unbounded controller's (``control.max_push_mm: null``, eq. 6 as the paper
    writes it); with the push bound (control/limits/push.py) the run pushes 0.5 mm at most and
    scans the whole path (docs/results.md, the push bound).
    """
    # Without the lift-and-reconfigure (which would carry the run past the edge; the check
    # plans it as the scan does, tests/sim/test_path_check_reconfigure.py): the claim here is
    # the tissue the dry run sees.
    overrides = ["perception.mode=images", "sim.seed=1", "path.bscan_spacing_mm=1.0",
                 "control.stall_timeout_s=1.0", "control.visibility_reconfigure=false",
                 "control.max_push_mm=null"]  # fmt: skip
    base = build_scenario(load_config(None, overrides))
    assert base.config.sim.tissue == "rigid"
    assert dry_run_tissue(base.config) == "penetrable"
    assert dry_run_tissue(load_config(None, [])) == "rigid"  # model mode senses the lens itself
    scan = scan_scenario(base, build_path(base, TOWARDS_BOTTOM_RIGHT_PX, base.q_initial, None))
    check = check_path(scan)
    predicted = [p.reachable for p in check.per_point]
    run = run_scan(scan)
    tl = run.timeline
    rows = zip(tl["k"], tl["thresholds_held"], tl["at_point"], strict=True)
    reached = sorted({int(k) for k, held, at in rows if held and at})
    assert run.stalled and not run.done
    stuck = max(int(k) for k in tl["k"])
    # The run reaches a prefix and stalls at the next point; the check says the same.
    assert reached == list(range(stuck))
    assert predicted[:stuck] == [True] * stuck
    assert not any(predicted[stuck:])
    assert "bottom edge" in check.per_point[stuck].reason
