"""``octscan replay``: a real recording of a scan through the service, replayed.

One real-time ``bridge-sim`` process and one service runtime make a 60-step scan; they are
closed before the replays run, which need nothing but the file.

What a replay can promise (octscan.service.replay, "What the recording does not say"): the
recording holds when messages arrived, not when the loop read them, so an unchanged replay
reproduces the recorded commands exactly up to the first step whose reading it cannot tell
(measured, not asserted, beyond the first step); a replay is a pure function of the file, so
a change is measured exactly against the unchanged replay.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from octscan.controller.recording import ScanRecorder
from octscan.errors import ConfigError, OctscanError
from octscan.scan.result import Q_COLUMNS
from octscan.service.replay import (
    ReplayError,
    ReplayReport,
    read_recorded_scan,
    replay_config,
    replay_recording,
)

STEPS = 60


POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


@pytest.fixture(scope="module")
def recorded(
    tmp_path_factory: pytest.TempPathFactory, twin_service: Any, scan_end: Any
) -> Iterator[dict[str, Any]]:
    with twin_service(tmp_path_factory.mktemp("scans"), f"control.max_steps={STEPS}") as (
        client, runtime, config,
    ):  # fmt: skip
        assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
        start = client.post("/api/scan/start")
        assert start.status_code == 200, start.text
        scan_id = start.json()["id"]
        final = scan_end(client, scan_id)
        recording = runtime.scan(scan_id).directory / "scan.mcap"
    # "stalled" after the step budget (not done: its path is not); "fault" if the machine stalled
    # the twin for seconds, which the replay must then reproduce too.
    assert final["state"] in ("stalled", "fault"), final
    yield {"file": recording, "config": config, "state": final["state"],
           "steps": len(read_recorded_scan(recording).commands)}  # fmt: skip


@pytest.fixture(scope="module")
def unchanged(recorded: dict[str, Any]) -> ReplayReport:
    return replay_recording(recorded["file"])


def test_the_replay_rebuilds_the_scan_the_service_ran(recorded):
    scan = read_recorded_scan(recorded["file"])
    # The recorded config validates back to the very config of the run (an ulp matters).
    assert replay_config(scan.path["config"], []) == recorded["config"]
    steps = recorded["steps"]
    assert 0 < steps <= STEPS and sorted(scan.telemetry)[: steps - 1] == list(range(steps - 1))


def test_an_unchanged_replay_sends_the_recorded_commands_as_far_as_the_file_tells(
    recorded, unchanged
):
    report = unchanged
    print("\n" + report.summary())
    steps = recorded["steps"]
    assert report.steps_recorded == report.steps_replayed == steps
    if recorded["state"] == "stalled":
        assert report.replay_end.startswith(f"step budget (control.max_steps = {STEPS}) spent")
    # The first step starts from the robot at rest: its inputs do not depend on when they were
    # read, and the replay sends bit for bit the recorded command.
    assert report.per_step[0]["dq"] == [0.0] * 5
    # The recording holds what every step read (joint state, frame and B-scan): the replay
    # gives each step exactly that, and sends bit for bit every recorded command.
    assert report.first_difference is None, report.summary()
    assert report.identical_steps == steps
    for step in report.per_step:
        assert step["q_replayed"] == step["q_recorded"]  # exact, not within a tolerance
    assert report.same_k


def test_a_replay_is_a_function_of_the_file(recorded, unchanged):
    again = replay_recording(recorded["file"])
    assert [s["q_replayed"] for s in again.per_step] == [
        s["q_replayed"] for s in unchanged.per_step
    ]


def test_an_override_to_the_recorded_value_changes_nothing(recorded):
    weight = read_recorded_scan(recorded["file"]).path["config"]["control"]["weights"]["image"]
    report = replay_recording(recorded["file"], [f"control.weights.image={weight!r}"])
    c = report.against_unchanged
    assert c is not None and c.first_difference is None
    assert c.identical_steps == c.steps_compared == recorded["steps"]
    assert all(v == 0.0 for v in c.max_abs_diff.values())


def test_a_changed_gain_differs_and_the_report_says_from_which_step_on_which_joints(
    recorded, unchanged, tmp_path
):
    report = replay_recording(recorded["file"], ["control.weights.image=0.3"])
    print("\n" + report.summary())
    c = report.against_unchanged
    assert c is not None and report.overrides == ["control.weights.image=0.3"]
    first = c.first_difference
    assert first is not None
    assert all(not s["differs"] for s in c.per_step[:first])
    named = c.per_step[first]["differs"]
    assert named and set(named) <= set(Q_COLUMNS)
    dq = np.abs(np.asarray(c.per_step[first]["dq"]))
    assert sorted(named) == sorted(n for n, d in zip(Q_COLUMNS, dq, strict=True) if d > 1e-9)
    assert max(c.max_abs_diff.values()) > 1e-6
    # Against the recording it first differs where the first of the two differences comes.
    timing = unchanged.first_difference
    if timing != first:
        assert report.first_difference == min(
            first, recorded["steps"] if timing is None else timing
        )
    out = tmp_path / "replay.json"
    report.write_json(out)
    data = json.loads(out.read_text())
    assert data["against_unchanged"]["first_difference"] == first
    assert len(data["per_step"]) == recorded["steps"] and not data["identical"]


def test_a_truncated_recording_replays_its_complete_prefix(recorded, unchanged, tmp_path):
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(recorded["file"], cut)
    with cut.open("r+b") as f:
        f.truncate(int(cut.stat().st_size * 0.6))
    report = replay_recording(cut)
    assert 0 < report.steps_recorded < recorded["steps"]
    assert report.steps_replayed == report.steps_recorded
    assert "truncated" in report.recorded_end
    # The same file up to the cut gives the same commands, but for the last steps whose data
    # the cut may have taken.
    n = report.steps_recorded - 2
    assert [s["q_replayed"] for s in report.per_step[:n]] == [
        s["q_replayed"] for s in unchanged.per_step[:n]
    ]


def test_a_file_that_is_no_recording_is_refused_with_its_name(tmp_path):
    junk = tmp_path / "notes.txt"
    junk.write_text("not a recording\n")
    with pytest.raises(ReplayError, match="notes.txt") as err:
        replay_recording(junk)
    assert isinstance(err.value, OctscanError)
    other = tmp_path / "other.mcap"
    with ScanRecorder(other) as recorder:
        recorder.put_json("/events", {"kind": "note"}, 1)
    with pytest.raises(ReplayError, match="other.mcap.*no /path"):
        replay_recording(other)
    with pytest.raises(ReplayError, match="missing.mcap"):
        replay_recording(tmp_path / "missing.mcap")


def test_a_bad_override_is_a_config_error(recorded):
    with pytest.raises(ConfigError, match="control.weights.imag"):
        replay_recording(recorded["file"], ["control.weights.imag=0.3"])
    with pytest.raises(ReplayError, match="tolerance"):
        replay_recording(Path(recorded["file"]), tol=-1.0)
