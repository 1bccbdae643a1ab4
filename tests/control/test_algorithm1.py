"""Algorithm 1's scan progress: which desired point each step aims at, and its mode.

The rules (Section VI-C, Fig. 4 and Fig. 6 (b)):

- the first ``initial_steps`` steps aim at point 0 (initial positioning);
- with thresholds, k advances only after a step that ends with e_o < e_o,t, e_i < e_i,t and
  contact; the step after such a step is a tracking step, after any other step the controller
  positions on the same point; the scan is done once the last point has been held;
- without thresholds k advances after every step from the end of the initial positioning on,
  all those steps are tracking steps, and the scan is done after the step aimed at the last point.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from octscan.config import load_config
from octscan.control.algorithm1 import Mode, ScanProgress, Thresholds
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

E_O, E_I = 0.1, 10.0
WITH = Thresholds(E_O, E_I, True)
WITHOUT = Thresholds(E_O, E_I, False)
GOOD = (0.5 * E_O, 0.5 * E_I, True)
"""Errors that satisfy all three conditions of line 14."""
BAD = (0.5, 50.0, False)


def run(progress: ScanProgress, outcomes) -> list[tuple[int, Mode, bool]]:
    """Feed step outcomes; returns (k aimed at, mode, held) per step actually run."""
    log = []
    for errs in outcomes:
        if progress.done:
            break
        k, mode = progress.k, progress.mode
        log.append((k, mode, progress.finish_step(*errs)))
    return log


def spec(n_points: int, initial: int, enabled: bool, held: list[bool]) -> list[tuple[int, Mode]]:
    """The rules above, written out independently: (k, mode) of each step run."""
    out: list[tuple[int, Mode]] = []
    k, prev_held = 0, False
    for i, h in enumerate(held):
        if i < initial:
            mode = Mode.POSITIONING
        elif not enabled:
            mode = Mode.TRACKING
        else:
            mode = Mode.TRACKING if prev_held and i - 1 >= initial - 1 else Mode.POSITIONING
        out.append((k, mode))
        if i >= initial - 1 and (h or not enabled):
            if k == n_points - 1:
                break  # done
            k += 1
        prev_held = h
    return out


def test_initial_positioning_holds_point_zero_even_when_thresholds_hold():
    p = ScanProgress(10, WITH, initial_steps=5)
    log = run(p, [GOOD] * 5)
    assert [(k, m) for k, m, _ in log] == [(0, Mode.POSITIONING)] * 5
    assert all(h for _, _, h in log)
    # The last initial step held, so the next step tracks the next point.
    assert (p.k, p.mode) == (1, Mode.TRACKING)


def test_initial_positioning_that_fails_at_its_end_keeps_positioning():
    p = ScanProgress(10, WITH, initial_steps=5)
    run(p, [GOOD] * 4 + [BAD])
    assert (p.k, p.mode) == (0, Mode.POSITIONING)


@pytest.mark.parametrize(
    ("errors", "advances"),
    [
        (GOOD, True),
        ((0.5 * E_O, 0.5 * E_I, False), False),  # no contact
        ((E_O, 0.5 * E_I, True), False),  # orientation not strictly below e_o,t
        ((0.5 * E_O, E_I, True), False),  # image not strictly below e_i,t
        ((2 * E_O, 0.5 * E_I, True), False),
        ((0.5 * E_O, 2 * E_I, True), False),
        ((np.nextafter(E_O, 0), np.nextafter(E_I, 0), True), True),
    ],
    ids=["all", "no contact", "e_o = e_o,t", "e_i = e_i,t", "e_o high", "e_i high", "just below"],
)
def test_advance_needs_orientation_and_image_and_contact(errors, advances):
    p = ScanProgress(10, WITH, initial_steps=2)
    run(p, [BAD, BAD])  # initial positioning, ending without the thresholds
    assert p.k == 0
    ((k, mode, held),) = run(p, [errors])
    assert (k, mode) == (0, Mode.POSITIONING)
    assert held is advances
    assert p.k == (1 if advances else 0)
    assert p.mode is (Mode.TRACKING if advances else Mode.POSITIONING)


def test_failed_step_positions_on_the_same_point_then_tracks_after_success():
    p = ScanProgress(10, WITH, initial_steps=1)
    log = run(p, [GOOD, GOOD, BAD, BAD, GOOD, GOOD])
    assert [(k, m) for k, m, _ in log] == [
        (0, Mode.POSITIONING),  # initial positioning
        (1, Mode.TRACKING),  # after a held step
        (2, Mode.TRACKING),
        (2, Mode.POSITIONING),  # after the failed step: same point
        (2, Mode.POSITIONING),
        (3, Mode.TRACKING),
    ]


def test_done_after_the_last_point_is_held():
    p = ScanProgress(3, WITH, initial_steps=1)
    log = run(p, [GOOD, GOOD, BAD, GOOD, GOOD, GOOD])
    assert [k for k, _, _ in log] == [0, 1, 2, 2]
    assert p.done and p.mode is Mode.DONE
    assert p.k == 2 and p.reached == [True, True, True]


def test_not_done_while_the_last_point_fails():
    p = ScanProgress(3, WITH, initial_steps=1)
    run(p, [GOOD, GOOD] + [BAD] * 20)
    assert not p.done and p.k == 2 and p.mode is Mode.POSITIONING


@pytest.mark.parametrize("initial", [0, 1, 4])
def test_without_thresholds_every_step_advances_after_initial_positioning(initial):
    n = 6
    p = ScanProgress(n, WITHOUT, initial_steps=initial)
    log = run(p, [BAD] * 100)  # errors do not matter (Fig. 6 (b))
    ks = [k for k, _, _ in log]
    modes = [m for _, m, _ in log]
    assert ks == [0] * max(initial, 1) + list(range(1, n))
    assert modes == [Mode.POSITIONING] * initial + [Mode.TRACKING] * (len(log) - initial)
    assert len(log) == max(initial, 1) + n - 1
    assert p.done and p.mode is Mode.DONE


def test_single_point_path_with_thresholds():
    p = ScanProgress(1, WITH, initial_steps=3)
    log = run(p, [GOOD, BAD, BAD, BAD, GOOD, GOOD])
    # Held during initial positioning does not finish the scan; the first held step from the
    # end of the initial positioning on does.
    assert [k for k, _, _ in log] == [0, 0, 0, 0, 0]
    assert [m for _, m, _ in log] == [Mode.POSITIONING] * 5
    assert p.done and p.k == 0


def test_single_point_path_held_at_the_end_of_initial_positioning():
    p = ScanProgress(1, WITH, initial_steps=3)
    log = run(p, [BAD, BAD, GOOD, GOOD])
    assert len(log) == 3 and p.done


def test_single_point_path_without_thresholds():
    p = ScanProgress(1, WITHOUT, initial_steps=3)
    assert len(run(p, [BAD] * 10)) == 3 and p.done
    p = ScanProgress(1, WITHOUT, initial_steps=0)
    assert len(run(p, [BAD] * 10)) == 1 and p.done


def test_empty_path_is_refused():
    with pytest.raises(ValueError):
        ScanProgress(0, WITH, initial_steps=3)


@settings(max_examples=300, deadline=None)
@given(
    n_points=st.integers(1, 6),
    initial=st.integers(0, 5),
    enabled=st.booleans(),
    held=st.lists(st.booleans(), min_size=1, max_size=30),
)
def test_random_sequences_follow_the_rules(n_points, initial, enabled, held):
    p = ScanProgress(n_points, Thresholds(E_O, E_I, enabled), initial)
    log = run(p, [GOOD if h else BAD for h in held])
    expected = spec(n_points, initial, enabled, held)
    assert [(k, m) for k, m, _ in log] == expected
    finished = _finishes(expected, held, n_points, initial, enabled)
    assert p.done == (len(expected) < len(held) or finished)


def _finishes(expected, held, n_points, initial, enabled) -> bool:
    i = len(expected) - 1
    return expected[i][0] == n_points - 1 and i >= initial - 1 and (held[i] or not enabled)


@pytest.mark.parametrize("use_thresholds", [True, False])
def test_closed_loop_timeline_follows_the_rules(use_thresholds):
    sc = build_scenario(
        load_config(
            None,
            [
                "path.bscan_spacing_mm=1.0",  # the paper's: one step per point
                f"control.use_thresholds={str(use_thresholds).lower()}",
                "control.max_steps=250",
                "control.initial_positioning_steps=20",
            ],
        )
    )
    result = run_scan(sc)
    held = [bool(h) for h in result.column("thresholds_held")]
    expected = spec(len(sc.path_axis_mm), 20, use_thresholds, held)
    got = list(zip(result.column("k").tolist(), result.column("mode").tolist(), strict=True))
    assert got == [(k, m.value) for k, m in expected]
    assert result.column("k").max() > 1, "the scan did not get past the first points"
