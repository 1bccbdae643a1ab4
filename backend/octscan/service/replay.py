"""``octscan replay FILE``: a recorded scan re-run through perception, estimation and control.

The regression test of a gain change. A recording (:mod:`octscan.controller.recording`) holds what
the service's bridge client received during a scan, each message with the time it arrived, and
every command the scan sent. The replay builds the scan's scenario again from the recorded
``/path`` (its config, ``--set`` overrides on top, and the drawn path), runs a
:class:`~octscan.scan.stepper.ScanStepper` on the service's own plant classes
(:class:`~octscan.controller.live.LiveBridge`, :class:`~octscan.controller.live.LiveModelPlant`: the
code the scan ran) over a :class:`RecordedBridge` that plays the recorded sensor streams back in
recorded time, and compares each new command q with the recorded one.

**Timing model** (recorded time -> steps). A bridge message's ``log_time`` is when the client's
callback handled it, just after it became the stream's latest; a command's, when it was sent
(``/cmd/joints``); a step's timeline row (``/telemetry``) carries the wall time of its QP
(``step_ms``). A live step i reads its sensors at three moments, and the replay clock stands at
each of them in turn:

1. *before its QP* (perception.mode model: the desired point in the image, through the measured
   q_x, q_y): when step i-1's row was logged, the earliest moment the read can have happened
   (the latest is ``T_i - step_ms_i``, T_i the log time of command i; the first step, from the
   robot at rest, reads at the latest);
2. *after its command*: the live plant sends, then waits for a B-scan newer than the last one it
   took (the OCT is the control clock; the robot held meanwhile). The clock moves to T_i, then on
   through the recording until such a B-scan has arrived, and the step senses then:
   ``max(T_i, arrival of that B-scan)``. A wait that outlasts the plant's fault time raises
   SensorStale as it did live; a recording that ends first ends the replay;
3. *the start* (the plant built, its first measurement): the ``/path`` log time, or the arrival
   of the camera's first frame when the service had to wait for it (its seq is 0).

At each moment the plant sees, per stream, the newest message arrived by then, and the joint
states arrived by then in a :class:`~octscan.perception.joint_history.JointHistory` by their
stamps, as the live client's callbacks fill them. So the messages between command i and
command i+1 are split at the B-scan that paced step i's sensing, not at command i+1: what
arrives while step i+1 solves its QP was not seen by step i's sensing.

**What the recording does not say.** It holds when each message *arrived*, not when the control
thread *read* it. On a quiet machine the two agree within a fraction of a millisecond; on a busy
one the thread reads late, by up to tens of milliseconds (a stalled process delivers its queued
messages in a burst), and a joint state, frame or B-scan that arrived in between may or may not
have been seen. The replay cannot know; it places each read at the earliest moment it can have
happened (moments 1 and 2), which on eight recorded scans reproduced more steps than the latest.
From the first step whose reading it guesses otherwise, the replayed commands differ from the
recorded ones, and so do all later ones: q_cmd and the solver's warm start carry the difference.
(Eight 60-step scans on the twin, on a loaded two-core machine: the first difference came at
step 5 to 35, in one scan never.) Hence, with ``--set``, a second comparison: against the
unchanged replay, which reads the same messages at the same moments by construction, so that
every difference there is the change's. ``first_sensed_difference`` points at the first step
whose row shows the replay read other messages than the scan did (SENSED_COLUMNS). After a
difference, the replayed controller still sees the recorded robot, which followed the recorded
commands.

The newest message of each stream from *before* the recorder started (the start reads it) is not
in the file: the stream's first recorded message stands in for it, its seq lowered by one (the
missing one's), and the report names these stand-ins. The robot holds still before a scan, so
joint states agree exactly; B-scans and frames differ by their noise. A board on its own thread
(``perception.board_worker``) delivers results on the wall clock, which no recording holds.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Generic, TypeVar, cast

import numpy as np
from pydantic import BaseModel, ValidationError

from octscan.bridge import keys
from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient
from octscan.config import Config, _from_validation_error, apply_override
from octscan.controller.live import LiveBridge, LiveModelPlant, SensorStale
from octscan.controller.recording import RecordedMessage, read_recording, recording_summary
from octscan.errors import OctscanError
from octscan.perception.joint_history import JointHistory
from octscan.scan.image_sensing import ImageSensing
from octscan.scan.result import Q_COLUMNS
from octscan.scan.scan_path import build_path, scan_scenario
from octscan.scan.scenario import Scenario, build_scenario
from octscan.scan.sensing import ModelSensing, Sensing
from octscan.scan.stepper import ScanStepper
from octscan.types import FloatArray

PATH_TOPIC = "/path"
COMMAND_TOPIC = "/cmd/joints"
TELEMETRY_TOPIC = "/telemetry"
EVENTS_TOPIC = "/events"
"""The service's own JSON channels (:mod:`octscan.controller` writes them)."""

FRAME_TOPIC = f"/{keys.CAMERA_FRAME}"
BSCAN_TOPIC = f"/{keys.OCT_BSCAN}"
JOINTS_TOPIC = f"/{keys.STATE_JOINTS}"
TRUTH_TOPIC = f"/{keys.SIM_TRUTH}"
SENSOR_TOPICS = (JOINTS_TOPIC, FRAME_TOPIC, BSCAN_TOPIC, TRUTH_TOPIC)
READS_START_TOPIC = "/reads_start"
"""The bridge streams a scan's plant reads (status and faults never reach the controller)."""

SENSED_COLUMNS = ("contact_detected", "markers_seen")
"""Timeline columns that show what a step's sensing got, not what the controller decided: the
contact detected in its B-scan, the markers found in its frame (images mode; 0 without a new
frame). Where the replay's differ from the recording's, it read other sensor messages."""

DEFAULT_TOLERANCE = 1e-9
"""|Delta q| above which a joint counts as different [rad or mm, per joint]."""


class ReplayError(OctscanError):
    """A file that is not a scan recording, or a recording that cannot be replayed."""


class RecordingExhausted(ReplayError):
    """The replay needs what comes after the recording's end (a cut file, the scan's last step)."""


@dataclass(frozen=True)
class RecordedCommand:
    """One command the scan sent (``/cmd/joints``)."""

    step: int
    log_time_ns: int
    seq: int
    q: FloatArray
    """The commanded configuration (5,) [rad, rad, mm, mm, mm]."""


@dataclass
class RecordedScan:
    """The small channels of a recording: the path, the commands, the timeline, the end."""

    file: Path
    path: dict[str, Any]
    """The ``/path`` message: image_points_px, drawn_px, axis_c0_mm, q_drawing,
    visibility_rect_px and the scan's full ``config``."""
    path_log_time_ns: int
    commands: list[RecordedCommand]
    telemetry: dict[int, dict[str, Any]]
    """The timeline row of each step, by step."""
    telemetry_log_time_ns: dict[int, int]
    """When each step's row was logged, by step."""
    first_sensor: dict[str, RecordedMessage]
    """The first recorded message of each sensor topic (the stand-ins of the start)."""
    end_event: dict[str, Any] | None
    """The ``/events`` entry of kind "end" (state, reason); None in a cut recording."""
    file_end: str
    """How the file ends: "closed", "truncated" or "damaged" (recording_summary)."""
    recorder_behind: str | None = None
    """The last "recording fell behind" event: the recorder dropped messages."""
    reads: dict[int, dict[str, Any]] = field(default_factory=dict)
    """What each step's sensing read (``/telemetry``'s "reads": joint state stamp, frame and
    B-scan seq), by step; empty in a recording made before the service recorded them."""
    start_reads: dict[str, Any] | None = None
    """What the scan's first measurement read (``/reads_start``)."""


def read_recorded_scan(file: Path) -> RecordedScan:
    """The path, commands and timeline of a recording; ReplayError if it is no scan recording."""
    file = Path(file)
    if not file.is_file():
        raise ReplayError(f"{file}: no such file")
    path_data: dict[str, Any] | None = None
    path_time = 0
    commands: list[RecordedCommand] = []
    telemetry: dict[int, dict[str, Any]] = {}
    row_times: dict[int, int] = {}
    first: dict[str, RecordedMessage] = {}
    end_event: dict[str, Any] | None = None
    behind: str | None = None
    reads: dict[int, dict[str, Any]] = {}
    start_reads: dict[str, Any] | None = None
    try:
        for m in read_recording(file):
            if m.topic in SENSOR_TOPICS:
                first.setdefault(m.topic, m)
            elif m.topic == PATH_TOPIC and path_data is None:
                path_data, path_time = m.json(), m.log_time_ns
            elif m.topic == COMMAND_TOPIC:
                data = m.json()
                q = np.asarray(data["q"], dtype=float)
                commands.append(RecordedCommand(len(commands), m.log_time_ns, int(data["seq"]), q))
            elif m.topic == TELEMETRY_TOPIC:
                row = m.json()
                telemetry[int(row["step"])] = row
                row_times[int(row["step"])] = m.log_time_ns
                if isinstance(row.get("reads"), dict) and row["reads"]:
                    reads[int(row["step"])] = row["reads"]
            elif m.topic == READS_START_TOPIC:
                start_reads = m.json() or None
            elif m.topic == EVENTS_TOPIC:
                entry = m.json()
                if entry.get("kind") == "end":
                    end_event = entry
                elif entry.get("kind") == "error" and "fell behind" in str(entry.get("text")):
                    behind = str(entry["text"])
        file_end = recording_summary(file)["end"]
    except OctscanError as exc:  # RecordingError: not an MCAP file at all
        raise ReplayError(f"{file}: not a scan recording ({exc})") from exc
    except (ValueError, KeyError, TypeError) as exc:
        raise ReplayError(
            f"{file}: a scan channel does not hold what octscan writes ({exc!r})"
        ) from exc
    if path_data is None or "config" not in path_data:
        raise ReplayError(f"{file}: no {PATH_TOPIC} message with the scan's config: "
                          "not a recording of an octscan scan")  # fmt: skip
    return RecordedScan(file, path_data, path_time, commands, telemetry, row_times, first,
                        end_event, file_end, behind, reads, start_reads)  # fmt: skip


# -- the recorded bridge ------------------------------------------------------------------------

M = TypeVar("M")


class _RecordedStream(Generic[M]):
    """One stream as the client's cache held it: the latest message and its seq."""

    def __init__(self, bridge: RecordedBridge) -> None:
        self._bridge = bridge
        self._latest: M | None = None
        self.last_seq = -1

    def put(self, message: M, seq: int) -> None:
        self._latest = message
        self.last_seq = seq

    def latest(self) -> M | None:
        return self._latest

    def wait_for_seq(
        self, seq: int, timeout_s: float, until: Callable[[], bool] | None = None
    ) -> M | None:
        """StreamCache.wait_for_seq in recorded time: the clock runs on until it has arrived.

        ``until`` (the live loop's E-stop) ends the wait early as it would live.
        """
        if self._bridge.by_reads:  # the step's reads are in already: it is there or never comes
            return self._latest if self.last_seq >= seq else None
        stop = until or (lambda: False)
        arrived = self._bridge.run_until(lambda: self.last_seq >= seq or stop(), timeout_s)
        arrived = arrived and self.last_seq >= seq
        return self._latest if arrived else None


class RecordedBridge:
    """The recorded sensor streams, played back in recorded time, behind a client's interface.

    Offers what :class:`~octscan.controller.live.LiveBridge` uses of a
    :class:`~octscan.bridge.client.BridgeClient`: the ``frames``, ``bscans`` and ``truth``
    caches (``latest``, ``wait_for_seq``) and ``send_joint_command``, whose call for a new step
    moves the clock to the recorded command (a re-send while the plant waits for a B-scan is a
    hold, not a step). Joint states go into :attr:`joints` as the live callback adds them.
    """

    def __init__(self, scan: RecordedScan) -> None:
        self.scan = scan
        self.joints = JointHistory()
        self.frames: _RecordedStream[msg.EndoscopeFrame] = _RecordedStream(self)
        self.bscans: _RecordedStream[msg.BScan] = _RecordedStream(self)
        self.truth: _RecordedStream[msg.GroundTruth] = _RecordedStream(self)
        self.now_ns = 0
        """The replay clock: messages logged up to it have arrived [ns, recorded time]."""
        self.commands_sent = 0
        self.stand_ins: list[str] = []
        """Topics whose message from before the recording began was stood in for at the start."""
        self._awaiting_bscan = False
        self._pending: Iterator[RecordedMessage] = (
            m for m in read_recording(scan.file) if m.topic in SENSOR_TOPICS
        )
        self._next: RecordedMessage | None = next(self._pending, None)
        self._delivered: set[str] = set()
        self.by_reads = scan.start_reads is not None and len(scan.reads) > 0
        """The recording says what each step read: deliver exactly that (else: arrival times)."""
        if self.by_reads:
            self._load_by_reads()

    # -- the clock -------------------------------------------------------------------------
    def advance_to(self, time_ns: int) -> None:
        """Everything logged up to ``time_ns`` has arrived (the clock never goes back)."""
        self.now_ns = max(self.now_ns, int(time_ns))
        while self._next is not None and self._next.log_time_ns <= self.now_ns:
            self._arrive(self._next)
            self._next = next(self._pending, None)

    def run_until(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Let messages arrive in recorded order until ``ready()``, for at most ``timeout_s``.

        False on the timeout, the clock then at its end, as a live wait returns; raises
        RecordingExhausted when the recording ends first: what came next is not known.
        """
        deadline_ns = self.now_ns + round(timeout_s * 1e9)
        while not ready():
            upcoming = self._next
            if upcoming is None:
                elapsed_s = (self.now_ns - self.scan.path_log_time_ns) * 1e-9
                raise RecordingExhausted(f"the recording ends {elapsed_s:.3f} s into the scan, "
                                         "before the B-scan this step waits for")  # fmt: skip
            if upcoming.log_time_ns > deadline_ns:
                self.advance_to(deadline_ns)
                return False
            self.advance_to(upcoming.log_time_ns)
        self._awaiting_bscan = False
        return True

    def _arrive(self, m: RecordedMessage, seq_offset: int = 0) -> None:
        message = cast(Any, m.bridge_message())
        if seq_offset:
            header = replace(message.header, seq=message.header.seq + seq_offset)
            message = replace(message, header=header)
        self._delivered.add(m.topic)
        seq = int(message.header.seq)
        if m.topic == JOINTS_TOPIC:
            # As the service's client: its on_joint_state callback fills the history.
            self.joints.add(message.header.stamp_ns, message.position)
        elif m.topic == FRAME_TOPIC:
            self.frames.put(message, seq)
        elif m.topic == BSCAN_TOPIC:
            self.bscans.put(message, seq)
        elif m.topic == TRUTH_TOPIC:
            self.truth.put(message, seq)

    # -- read-exact playback ----------------------------------------------------------------
    def _load_by_reads(self) -> None:
        """Each sensor stream in the order a reader meets it.

        Joint states by stamp, frames and B-scans by seq, the ground truth by arrival.
        """
        self._joint_list: list[tuple[int, Any]] = []
        self._seq_lists: dict[str, list[tuple[int, Any]]] = {FRAME_TOPIC: [], BSCAN_TOPIC: []}
        self._truth_list: list[tuple[int, Any]] = []
        seen: set[tuple[str, int]] = set()
        for m in read_recording(self.scan.file):
            if m.topic not in SENSOR_TOPICS:
                continue
            message = cast(Any, m.bridge_message())
            key = (m.topic, int(message.header.seq))
            if key in seen:
                continue  # the caches written at the start may repeat a message
            seen.add(key)
            if m.topic == JOINTS_TOPIC:
                self._joint_list.append((int(message.header.stamp_ns), message))
            elif m.topic == TRUTH_TOPIC:
                self._truth_list.append((m.log_time_ns, message))
            else:
                self._seq_lists[m.topic].append((int(message.header.seq), message))
        self._joint_list.sort(key=lambda item: item[0])
        for items in self._seq_lists.values():
            items.sort(key=lambda item: item[0])
        self._cursor = {JOINTS_TOPIC: 0, FRAME_TOPIC: 0, BSCAN_TOPIC: 0, TRUTH_TOPIC: 0}

    def deliver_reads(self, reads: Mapping[str, Any], time_ns: int) -> None:
        """Make available exactly what a step read.

        The joint states up to the one it read, the frame and B-scan it took, and the ground
        truth by time (for the metrics).
        """
        bound = reads.get("joint_stamp_ns")
        joints = self._joint_list
        while bound is not None and self._cursor[JOINTS_TOPIC] < len(joints):
            stamp, message = joints[self._cursor[JOINTS_TOPIC]]
            if stamp > bound:
                break
            self.joints.add(stamp, message.position)
            self._cursor[JOINTS_TOPIC] += 1
        for topic, key, stream in ((FRAME_TOPIC, "frame_seq", self.frames),
                                   (BSCAN_TOPIC, "bscan_seq", self.bscans)):  # fmt: skip
            seq_bound = reads.get(key)
            items = self._seq_lists[topic]
            while seq_bound is not None and self._cursor[topic] < len(items):
                seq, message = items[self._cursor[topic]]
                if seq > seq_bound:
                    break
                stream.put(message, seq)
                self._cursor[topic] += 1
        truths = self._truth_list
        while (
            self._cursor[TRUTH_TOPIC] < len(truths)
            and truths[self._cursor[TRUTH_TOPIC]][0] <= time_ns
        ):
            message = truths[self._cursor[TRUTH_TOPIC]][1]
            self.truth.put(message, int(message.header.seq))
            self._cursor[TRUTH_TOPIC] += 1

    def start(self, time_ns: int) -> None:
        """The clock at the scan's start; a stream with nothing arrived yet gets its stand-in."""
        if self.by_reads and self.scan.start_reads is not None:
            self.now_ns = int(time_ns)
            self.deliver_reads(self.scan.start_reads, time_ns)
            return
        self.advance_to(time_ns)
        for topic in SENSOR_TOPICS:
            first = self.scan.first_sensor.get(topic)
            if topic in self._delivered or first is None or first.sequence == 0:
                continue  # seq 0: the stream's first message ever, nothing came before it
            # What the client held when the recorder started: the first recorded one's predecessor.
            self._arrive(first, seq_offset=-1)
            self.stand_ins.append(topic)

    def before_step(self, step: int) -> None:
        """Step ``step`` reads the sensors for its QP (timing model, 1)."""
        if self.by_reads:
            return  # the step's plant uses the reading of the previous sensing
        previous_row_ns = self.scan.telemetry_log_time_ns.get(step - 1)
        if previous_row_ns is not None:
            self.advance_to(previous_row_ns)
            return
        row = self.scan.telemetry.get(step)
        step_ms = None if row is None else row.get("step_ms")
        if step < len(self.scan.commands) and isinstance(step_ms, int | float) and step_ms >= 0:
            self.advance_to(self.scan.commands[step].log_time_ns - round(step_ms * 1e6))
        # Neither row (a cut recording): the clock stays where the last sensing left it.

    # -- the client's interface ------------------------------------------------------------
    def send_joint_command(self, position: FloatArray) -> int:
        """A step's command: the clock moves to when the recorded scan sent it (2)."""
        if self._awaiting_bscan:
            return -1  # the plant re-sends its command to hold the robot while it waits
        i = self.commands_sent
        if i >= len(self.scan.commands):
            raise RecordingExhausted(f"the recording holds {i} commands: no step {i} to replay")
        command = self.scan.commands[i]
        self.commands_sent += 1
        reads = self.scan.reads.get(i) if self.by_reads else None
        if reads is not None:
            self.now_ns = max(self.now_ns, command.log_time_ns)
            self.deliver_reads(reads, command.log_time_ns)
            return command.seq
        self.advance_to(command.log_time_ns)
        self._awaiting_bscan = True
        return command.seq


# -- the scan again -----------------------------------------------------------------------------


def replay_config(recorded: dict[str, Any], overrides: list[str]) -> Config:
    """The recorded scan's config with ``--set`` overrides applied on top (ConfigError if bad).

    Validation is not idempotent for the unit vectors it normalises (``robot.channel_axis`` comes
    back an ulp off): every value the overrides do not touch is kept as recorded, as the scan
    ran with it.
    """
    data = copy.deepcopy(recorded)
    for assignment in overrides:
        apply_override(data, assignment)
    try:
        config = Config.model_validate(data)
    except ValidationError as exc:
        raise _from_validation_error(exc) from exc
    overridden = tuple(a.split("=", 1)[0].strip() for a in overrides)
    return cast(Config, _keep_recorded(config, recorded, overridden, ""))


def _keep_recorded(
    model: BaseModel, recorded: dict[str, Any], overridden: tuple[str, ...], prefix: str
) -> BaseModel:
    update: dict[str, Any] = {}
    for name in type(model).model_fields:
        key = prefix + name
        if name not in recorded or any(key == o or key.startswith(o + ".") for o in overridden):
            continue
        value, raw = getattr(model, name), recorded[name]
        if isinstance(value, BaseModel) and isinstance(raw, dict):
            kept = _keep_recorded(value, raw, overridden, key + ".")
            if kept is not value:
                update[name] = kept
        elif _rounding_apart(value, raw):
            update[name] = list(raw) if isinstance(raw, list) else raw
    return model.model_copy(update=update) if update else model


def _rounding_apart(value: Any, raw: Any) -> bool:
    """Floats or float vectors of one shape that differ, by no more than rounding."""
    kinds = (float, list)
    if not (isinstance(value, kinds) and isinstance(raw, kinds)) or value == raw:
        return False
    try:
        a, b = np.asarray(value, dtype=float), np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        return False
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-12, atol=0.0))


def replay_scenario(scan: RecordedScan, config: Config) -> tuple[Scenario, bool]:
    """The scan's scenario on ``config``, and whether its rebuilt path is the recorded one."""
    base = build_scenario(config)
    p = scan.path
    path = build_path(base, p["image_points_px"], np.asarray(p["q_drawing"], dtype=float),
                      p["visibility_rect_px"])  # fmt: skip
    recorded_axis = np.asarray(p.get("axis_c0_mm", []), dtype=float)
    same = recorded_axis.shape == path.axis_c0_mm.shape and bool(
        np.array_equal(recorded_axis, path.axis_c0_mm)
    )
    return scan_scenario(base, path), same


def start_time_ns(scan: RecordedScan) -> int:
    """When the scan's plant was built: after /path, or after the first frame it waited for."""
    start = scan.path_log_time_ns
    frame = scan.first_sensor.get(FRAME_TOPIC)
    if frame is not None and frame.sequence == 0:
        start = max(start, frame.log_time_ns)  # the service had no frame yet: it waited for one
    return start


@dataclass
class ReplayRun:
    """One replay of a recording: the commands it sent, its timeline rows, why it stopped."""

    q: list[FloatArray] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)
    end: str = ""
    stand_ins: list[str] = field(default_factory=list)


def run_replay(scan: RecordedScan, scenario: Scenario) -> ReplayRun:
    """The scan's steps again on ``scenario``, as far as the recording goes."""
    bridge = RecordedBridge(scan)
    bridge.start(start_time_ns(scan))
    run = ReplayRun(stand_ins=list(bridge.stand_ins))
    sensing: Sensing | None = None
    try:
        sensing, stepper = _start_scan(scenario, bridge, run.q)
        for i in range(len(scan.commands)):
            if stepper.finished:
                break
            bridge.before_step(i)
            row = stepper.step()
            if row is None:
                break
            run.rows.append(dict(row))
        run.end = _stepper_end(stepper, len(scan.commands))
    except SensorStale as exc:
        run.end = f"sensor stale: {exc} (the live plant would have faulted)"
    except RecordingExhausted as exc:
        run.end = str(exc)
    except OctscanError as exc:  # the live loop fails the scan on these too: it is the result
        run.end = f"{type(exc).__name__}: {exc}"
    finally:
        if sensing is not None:
            sensing.close()
    return run


def _start_scan(
    scenario: Scenario, bridge: RecordedBridge, sent_q: list[FloatArray]
) -> tuple[Sensing, ScanStepper]:
    """The service's ``_begin`` on the recorded bridge: the live plant of the perception mode."""
    stale_s = scenario.config.service.sensor_timeout_s
    # LiveBridge uses only frames, bscans, truth and send_joint_command of its client.
    client = cast(BridgeClient, bridge)
    images = scenario.config.perception.mode == "images"
    plant = (LiveBridge if images else LiveModelPlant)(client, bridge.joints, scenario, stale_s)
    plant.on_command.append(lambda seq, x, q: sent_q.append(np.array(q, dtype=float)))
    sensing: Sensing
    if isinstance(plant, LiveModelPlant):
        sensing = ModelSensing(scenario, plant)
    else:
        sensing = ImageSensing(scenario, plant)
    try:
        return sensing, ScanStepper(scenario, sensing)
    except BaseException:
        sensing.close()
        raise


def _stepper_end(stepper: ScanStepper, recorded: int) -> str:
    result = stepper.result
    if result.done:
        return "path done"
    if result.stopped_by:
        return result.stopped_by
    if stepper.steps >= stepper.scenario.config.control.max_steps:
        return "step budget (control.max_steps) spent"
    return f"all {recorded} recorded steps replayed"


# -- the report ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """Replayed commands against reference ones (the recording's, or the unchanged replay's).

    ``per_step`` holds, for each step both have: ``q_<reference>`` and ``q_replayed`` (5,), their
    difference ``dq`` (replayed - reference), ``differs`` (the joints of Q_COLUMNS off by more
    than the tolerance), and the path index ``k`` and mode of each (None without a row).
    """

    reference: str
    """"recorded" or "unchanged"."""
    steps_compared: int
    identical_steps: int
    """Steps whose every joint agrees within the tolerance."""
    first_difference: int | None
    """The first step with a joint off by more than the tolerance (None: none)."""
    max_abs_diff: dict[str, float]
    """max |q_replayed - q_reference| per joint over the compared steps [rad or mm]."""
    same_k: bool
    """The replay aimed at the same path index k at every step both have a row of."""
    first_k_difference: int | None
    per_step: list[dict[str, Any]]


def compare_commands(
    reference: str,
    q_ref: list[FloatArray],
    rows_ref: dict[int, dict[str, Any]],
    run: ReplayRun,
    tol: float,
) -> Comparison:
    """Step by step, q of ``run`` against ``q_ref`` (and k against ``rows_ref``)."""
    per_step: list[dict[str, Any]] = []
    n = min(len(q_ref), len(run.q))
    max_abs = np.zeros(len(Q_COLUMNS))
    first: int | None = None
    first_k: int | None = None
    for i in range(n):
        dq = run.q[i] - q_ref[i]
        max_abs = np.maximum(max_abs, np.abs(dq))
        differs = [name for name, d in zip(Q_COLUMNS, dq, strict=True) if not abs(d) <= tol]
        if differs and first is None:
            first = i
        ref_row = rows_ref.get(i)
        row = run.rows[i] if i < len(run.rows) else None
        k_ref = None if ref_row is None else int(ref_row["k"])
        k_new = None if row is None else int(row["k"])
        if k_ref is not None and k_new is not None and k_ref != k_new and first_k is None:
            first_k = i
        per_step.append({
            "step": i, f"q_{reference}": q_ref[i].tolist(), "q_replayed": run.q[i].tolist(),
            "dq": dq.tolist(), "differs": differs,
            f"k_{reference}": k_ref, "k_replayed": k_new,
            f"mode_{reference}": None if ref_row is None else ref_row.get("mode"),
            "mode_replayed": None if row is None else row.get("mode"),
        })  # fmt: skip
    return Comparison(
        reference=reference,
        steps_compared=n,
        identical_steps=sum(1 for s in per_step if not s["differs"]),
        first_difference=first,
        max_abs_diff={name: float(v) for name, v in zip(Q_COLUMNS, max_abs, strict=True)},
        same_k=first_k is None,
        first_k_difference=first_k,
        per_step=per_step,
    )


def first_sensed_difference(recorded: dict[int, dict[str, Any]], run: ReplayRun) -> int | None:
    """The first step whose row shows the replay read other sensor values than the scan."""
    for i, row in enumerate(run.rows):
        rec = recorded.get(i)
        if rec is not None and any(_value(rec.get(c)) != _value(row.get(c))
                                   for c in SENSED_COLUMNS):  # fmt: skip
            return i
    return None


def _value(v: Any) -> Any:
    # The recorded rows are JSON: NaN was written as null.
    return None if isinstance(v, float) and not math.isfinite(v) else v


@dataclass(frozen=True)
class ReplayReport:
    """Where a replay's commands differ from the recorded ones (module doc: the timing model).

    The top-level fields compare against the recording; ``against_unchanged`` (with
    ``--set`` overrides) against the replay without them, which sees the same inputs at the
    same times and so shows the change alone.
    """

    file: str
    steps_recorded: int
    """Commands in the recording."""
    steps_replayed: int
    """Commands the replay sent."""
    identical_steps: int
    first_difference: int | None
    max_abs_diff: dict[str, float]
    same_k: bool
    first_k_difference: int | None
    first_sensed_difference: int | None
    """The first step whose row shows the replay read other sensor values than the scan."""
    tolerance: float
    overrides: list[str]
    recorded_end: str
    """Why the recorded scan ended (its end event), or how the file ends without one."""
    replay_end: str
    """Why the replay stopped."""
    stand_ins: list[str]
    """Topics whose message from before the recording began was stood in for at the start."""
    notes: list[str]
    per_step: list[dict[str, Any]]
    """Against the recording: q_recorded, q_replayed, dq, differs, k_*, mode_* (Comparison)."""
    against_unchanged: Comparison | None = None

    @property
    def steps_compared(self) -> int:
        return len(self.per_step)

    @property
    def against_recording(self) -> Comparison:
        """The top-level fields as a :class:`Comparison`."""
        return Comparison(
            "recorded", self.steps_compared, self.identical_steps, self.first_difference,
            self.max_abs_diff, self.same_k, self.first_k_difference, self.per_step,
        )  # fmt: skip

    @property
    def identical(self) -> bool:
        """Every step agrees with the recording and the replay sent as many commands."""
        return self.first_difference is None and self.steps_recorded == self.steps_replayed

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``--json OUT``)."""
        return asdict(self) | {"steps_compared": self.steps_compared,
                               "identical": self.identical}  # fmt: skip

    def write_json(self, out: Path) -> None:
        Path(out).write_text(json.dumps(self.to_dict(), indent=2))

    def summary(self) -> str:
        """A few lines for the terminal."""
        change = f"with {' '.join(self.overrides)}" if self.overrides else "unchanged"
        lines = [f"replay of {self.file} {change}"]
        lines += _comparison_lines("against the recording", self.against_recording, self.tolerance)
        if self.first_sensed_difference is not None:
            lines.append(
                "  the replay read other sensor messages than the scan from step "
                f"{self.first_sensed_difference} (the file holds arrival times, not read times)"
            )
        if self.against_unchanged is not None:
            lines += _comparison_lines(
                "against the unchanged replay", self.against_unchanged, self.tolerance
            )
        lines.append(f"  steps: {self.steps_recorded} recorded, {self.steps_replayed} replayed")
        lines.append(f"  recorded scan: {self.recorded_end}; replay: {self.replay_end}")
        if self.stand_ins:
            lines.append(f"  stood in at the start: {', '.join(self.stand_ins)}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


def _comparison_lines(title: str, c: Comparison, tol: float) -> list[str]:
    lines = [f"  {title}: {c.identical_steps}/{c.steps_compared} steps identical (tol {tol:g})"]
    if c.first_difference is not None:
        joints = ", ".join(c.per_step[c.first_difference]["differs"])
        lines.append(f"    first difference at step {c.first_difference}: {joints}")
    lines.append("    max |dq|: " + ", ".join(f"{k} {v:.3g}" for k, v in c.max_abs_diff.items()))
    k = c.first_k_difference
    lines.append("    path index k: " + ("the same at every step" if k is None
                                         else f"differs from step {k}"))  # fmt: skip
    return lines


def replay_recording(
    path: Path,
    overrides: list[str] | None = None,
    tol: float = DEFAULT_TOLERANCE,
    against_unchanged: bool = True,
) -> ReplayReport:
    """Re-run a recorded scan, with ``--set`` overrides, and compare its commands with the record.

    With overrides (and ``against_unchanged``) the recording is also replayed without them, and
    the two replays compared. Raises ReplayError for a file that is not a scan recording,
    ConfigError for a bad override; a recording cut short replays the steps it holds.
    """
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol >= 0):
        raise ReplayError(f"the tolerance must be finite and >= 0, got {tol!r}")
    overrides = list(overrides or [])
    scan = read_recorded_scan(Path(path))
    config = replay_config(scan.path["config"], overrides)
    scenario, same_path = replay_scenario(scan, config)
    run = run_replay(scan, scenario)
    recorded_q = [c.q for c in scan.commands]
    main = compare_commands("recorded", recorded_q, scan.telemetry, run, tol)
    baseline: Comparison | None = None
    if overrides and against_unchanged:
        unchanged = run_replay(
            scan, replay_scenario(scan, replay_config(scan.path["config"], []))[0]
        )
        rows = dict(enumerate(unchanged.rows))
        baseline = compare_commands("unchanged", unchanged.q, rows, run, tol)
    notes: list[str] = []
    if not same_path:
        notes.append("the path rebuilt on this config differs from the recorded one")
    if scan.recorder_behind is not None:
        notes.append(f"the recording misses messages: {scan.recorder_behind}")
    if config.perception.board_worker:
        notes.append("perception.board_worker: the board's results came on the wall clock, "
                     "which no recording holds; the replay cannot follow them exactly")  # fmt: skip
    end = scan.end_event
    recorded_end = (
        f"{end.get('state')}: {end.get('reason')}" if end is not None
        else f"no end event (the file is {scan.file_end})"
    )  # fmt: skip
    return ReplayReport(
        file=str(scan.file),
        steps_recorded=len(scan.commands),
        steps_replayed=len(run.q),
        identical_steps=main.identical_steps,
        first_difference=main.first_difference,
        max_abs_diff=main.max_abs_diff,
        same_k=main.same_k,
        first_k_difference=main.first_k_difference,
        first_sensed_difference=first_sensed_difference(scan.telemetry, run),
        tolerance=float(tol),
        overrides=overrides,
        recorded_end=recorded_end,
        replay_end=run.end,
        stand_ins=run.stand_ins,
        notes=notes,
        per_step=main.per_step,
        against_unchanged=baseline,
    )
