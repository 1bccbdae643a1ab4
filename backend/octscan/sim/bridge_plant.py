"""The scan's robot behind zenoh: ``sim run --set sim.transport=bridge``.

:class:`BridgePlant` offers the interface of the in-process
:class:`~octscan.scan.kinematic_sim.KinematicSim` (measure, command, camera position, normal
estimate) on top of a :class:`BridgeClient`. It starts its own ``octscan bridge-sim`` process
with the same configuration (``sim.bridge_process: spawn``, on a free loopback port) or joins a
running one (``connect``). Commands go out in joint
space x through the mapping module (Fig. 3); in lock-step each controller step advances the twin
by ``twin.control_period_s``; in real time the loop is paced by the wall clock.

Measurements in this mode are the twin's ground truth, as the in-process simulation's are
(perception from the twin's images is ``perception.mode: images``, a later stage): the same scan,
through a separate process and the wire protocol.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient, BridgeError
from octscan.bridge.messages import GroundTruth
from octscan.bridge.transport import NewestTaker, session_settings
from octscan.control.contact_state import ContactState
from octscan.perception.joint_history import JointHistory
from octscan.processes import ChildProcess, free_loopback_port
from octscan.scan.ground_truth import probe_from_truth
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import Measurement, normal_estimate
from octscan.types import FloatArray
from octscan.world.contact_model import oct_gap_mm


class BridgeProcess(ChildProcess):
    """An ``octscan bridge-sim`` child process with a given configuration."""

    def __init__(self, config_data: dict[str, Any], extra_args: list[str] | None = None) -> None:
        super().__init__("bridge-sim", config_data, extra_args, error=BridgeError)


class BridgePlant:
    """The true robot of a scan, reached over the wire protocol."""

    def __init__(
        self,
        scenario: Scenario,
        subscribe_images: bool = False,
        on_joint_state: Callable[[msg.JointState], None] | None = None,
    ) -> None:
        self.scenario = scenario
        cfg = scenario.config
        self.rng = np.random.default_rng(cfg.sim.seed)
        self.lockstep = cfg.twin.time_mode == "lockstep"
        self.period_s = cfg.twin.control_period_s
        self.process: BridgeProcess | None = None
        config = cfg
        if cfg.sim.bridge_process == "spawn" and not cfg.bridge.zenoh_config:
            endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
            data = cfg.model_dump(mode="json")
            data["bridge"]["endpoint"] = endpoint
            self.process = BridgeProcess(data)
            config = cfg.model_copy(
                update={"bridge": cfg.bridge.model_copy(update={"endpoint": endpoint})}
            )
        try:
            self.client = BridgeClient(
                session_settings(config, "backend"),
                robot=cfg.bridge.robot_id,
                heartbeat_period_s=cfg.bridge.heartbeat_period_s,
                subscribe_images=subscribe_images,
                on_joint_state=on_joint_state,
            )
            self._wait_until_up(cfg.bridge.connect_timeout_s)
        except BaseException:
            self.close()
            raise
        self._next_deadline = time.monotonic()

    def _wait_until_up(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            if self.process is not None:
                self.process.check_running()
            try:
                self.client.wait_for_bridge(min(0.5, max(0.01, deadline - time.monotonic())))
            except BridgeError:
                if time.monotonic() >= deadline:
                    raise
                continue
            break
        if self.lockstep:
            status = self.client.status.wait_for_seq(0, timeout_s)
            if status is not None and status.time_mode != "lockstep":
                raise BridgeError(
                    "the bridge runs in real time; twin.time_mode=lockstep needs a lock-step twin"
                )
            self.client.sim_step(self.period_s)  # the first truth after the start
        else:
            if self.client.truth.wait_for_next(timeout_s) is None:
                raise BridgeError("the bridge sends no ground truth (is it a digital twin?)")

    # -- the KinematicSim interface --------------------------------------------------------------
    def _truth(self) -> GroundTruth:
        truth = self.client.truth.latest()
        if truth is None:
            raise BridgeError("no ground truth received from the twin")
        return truth

    def measure(self) -> Measurement:
        sc = self.scenario
        t = self._truth()
        probe = probe_from_truth(sc, t)
        model = sc.model.probe(np.asarray(t.q_true))
        noise = sc.config.sim.image_noise_px
        s = probe.s_ck_px + (self.rng.normal(0.0, noise, 2) if noise > 0 else 0.0)
        gap = t.gap_mm if t.gap_mm < 1e8 else math.inf
        if sc.config.sim.tissue == "rigid":
            # The commanded penetration the rigid tissue absorbed, as the in-process sim reports.
            sheath = sc.config.robot.sheath_radius_mm
            pushed = max(0.0, -oct_gap_mm(model.t_c0_oct, model.n, sc.plane, sheath))
        else:
            pushed = t.penetration_mm
        return Measurement(
            n=probe.n,
            s_px=s,
            contact=ContactState(t.contact_state),
            gap_mm=gap,
            truth=probe,
            pushed_mm=pushed,
        )

    def command(self, q_cmd: FloatArray) -> None:
        """Send q_cmd (as joints x) and let the twin carry it out for one control period."""
        x = self.scenario.mapping.to_joints(q_cmd)
        seq = self.client.send_joint_command(x)
        if self.lockstep:
            self.client.sim_step(self.period_s, after_command_seq=seq)
            return
        self._next_deadline += self.period_s
        delay = self._next_deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            self._next_deadline = time.monotonic()
        if self.process is not None:
            self.process.check_running()

    def true_q(self) -> FloatArray:
        return np.asarray(self._truth().q_true)

    def camera_position(self) -> FloatArray:
        return np.asarray(self._truth().camera_position_c0_mm)

    def desired_in_image(self, t_d: FloatArray) -> FloatArray:
        return self.scenario.camera.project(t_d - self.camera_position())

    def normal_estimate(self) -> FloatArray:
        return normal_estimate(self.scenario, self.rng)

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self.process is not None:
            self.process.close()


class BridgeSensorPlant(BridgePlant):
    """The twin over zenoh with its images, for ``perception.mode: images``.

    The interface of :class:`~octscan.sim.twin_plant.TwinPlant`: the newest frame and B-scan,
    the joint states by stamp, the ground truth. In lock-step ``sim_step`` returns once the
    images it announced have arrived.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.joints = JointHistory()
        super().__init__(
            scenario,
            subscribe_images=True,
            on_joint_state=lambda state: self.joints.add(state.header.stamp_ns, state.position),
        )
        self._frames = NewestTaker(self.client.frames)
        self._bscans = NewestTaker(self.client.bscans)
        if self.client.frames is None or self.client.bscans is None:
            raise BridgeError("the bridge client does not receive images")
        deadline = time.monotonic() + scenario.config.bridge.connect_timeout_s
        # Run still until the first frame and B-scan are in (the path is drawn on that frame).
        while self.client.frames.latest() is None or self.client.bscans.latest() is None:
            if time.monotonic() > deadline:
                raise BridgeError("the bridge sends no endoscope frames or B-scans")
            if self.lockstep:
                self.client.sim_step(self.period_s)
            else:
                time.sleep(0.01)

    def new_frame(self) -> msg.EndoscopeFrame | None:
        return self._frames.take()

    def new_bscan(self) -> msg.BScan | None:
        return self._bscans.take()

    def ground_truth(self) -> msg.GroundTruth:
        return self._truth()
