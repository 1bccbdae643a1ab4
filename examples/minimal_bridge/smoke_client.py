#!/usr/bin/env python3
"""Smoke test for bridge.py: plays the octscan backend (stdlib + zenoh only).

    python smoke_client.py [--endpoint tcp/127.0.0.1:7447] [--robot myrobot] [--no-spawn]

By default it starts bridge.py itself as a subprocess; with --no-spawn it connects to a running
bridge. It declares the backend liveliness token, sends heartbeats and JointCommands, and checks
motion, watchdog, backend-lost, E-stop, rejection counters, fault events and rates.
Exit code 0 = all passed.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import bridge as B  # noqa: E402  (the codec; bridge.py itself is stdlib + zenoh)
import zenoh  # noqa: E402

FAILS = []


def check(name, cond, detail=""):
    print("%s  %s %s" % ("ok  " if cond else "FAIL", name, detail), flush=True)
    if not cond:
        FAILS.append(name)


def wait_for(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


class Backend:
    def __init__(self, endpoint, robot):
        self.robot = robot
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.lock = threading.Lock()
        self.state = self.status = None
        self.faults, self.counts, self.seqs = [], {}, {}
        self.max_speed = [0.0] * 5
        self.bridge_alive = False
        for suffix, typ in [("state/joints", "JointState"), ("status", "BridgeStatus"),
                            ("fault", "Fault"), ("heartbeat/bridge", "Heartbeat")]:
            self.session.declare_subscriber(self.key(suffix), self._handler(suffix, typ))
        self.session.liveliness().declare_subscriber(self.key("alive/bridge"), self._on_token,
                                                     history=True)
        self.token = self.session.liveliness().declare_token(self.key("alive/backend"))
        self.seq = {}
        self.heartbeats = True      # False: a hung backend; "bad": heartbeats of version 2
        self.streaming = None       # (position, velocity_limit) streamed at 50 Hz, or None
        self.running = True
        threading.Thread(target=self._loop, daemon=True).start()

    def key(self, suffix, version=1):
        return "octscan/v%d/%s/%s" % (version, self.robot, suffix)

    def _handler(self, suffix, typ):
        def on_sample(sample):
            msg = B.decode(typ, sample.payload.to_bytes())
            with self.lock:
                self.counts[suffix] = self.counts.get(suffix, 0) + 1
                seq, last = msg["header"]["seq"], self.seqs.get(suffix)
                if last is not None and seq != last + 1:
                    self.counts["gaps/" + suffix] = self.counts.get("gaps/" + suffix, 0) + 1
                self.seqs[suffix] = seq
                if typ == "JointState":
                    self.state = msg
                    self.max_speed = [max(a, abs(v))
                                      for a, v in zip(self.max_speed, msg["velocity"])]
                elif typ == "BridgeStatus":
                    self.status = msg
                elif typ == "Fault":
                    self.faults.append(msg)
        return on_sample

    def _on_token(self, sample):
        self.bridge_alive = sample.kind == zenoh.SampleKind.PUT

    def header(self, suffix):
        seq = self.seq.get(suffix, 0)
        self.seq[suffix] = seq + 1
        return {"protocol_version": 1, "protocol_minor": 0, "seq": seq, "stamp_ns": time.time_ns()}

    def command(self, position, velocity_limit=(0.0,) * 5, header=None, version=1):
        fields = {"header": header or self.header("cmd/joints"), "position": list(position),
                  "velocity_limit": list(velocity_limit)}
        self.put(self.key("cmd/joints", version), B.encode("JointCommand", fields))

    def estop(self, engage, version=1, header=None):
        fields = {"header": header or self.header("cmd/estop"), "engage": engage,
                  "reason": "smoke test"}
        self.put(self.key("cmd/estop", version), B.encode("EStop", fields))

    def put(self, key, payload, block=True):
        """QoS of keys.json: commands and E-stops real-time, express, never dropped."""
        self.session.put(key, payload, priority=zenoh.Priority.REAL_TIME, express=True,
                         congestion_control=zenoh.CongestionControl.BLOCK if block
                         else zenoh.CongestionControl.DROP)

    def _loop(self):
        while self.running:
            if self.heartbeats:
                header = self.header("heartbeat/backend")
                if self.heartbeats == "bad":   # fails check 3: must not count as a heartbeat
                    header["protocol_version"] = 2
                self.put(self.key("heartbeat/backend"), B.encode(
                    "Heartbeat", {"header": header, "sender": "backend", "period_s": 0.02}),
                    block=False)
            if self.streaming:
                self.command(*self.streaming)
            time.sleep(0.02)

    def pos(self):
        with self.lock:
            return list(self.state["position"])

    def st(self):
        with self.lock:
            return dict(self.status)


def near(a, b, tol=1e-6):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--endpoint", default="tcp/127.0.0.1:7447")
    ap.add_argument("--robot", default="myrobot")
    ap.add_argument("--no-spawn", action="store_true")
    args = ap.parse_args()
    proc = None
    if not args.no_spawn:
        proc = subprocess.Popen([sys.executable, os.path.join(HERE, "bridge.py"), "--endpoint",
                                 args.endpoint, "--robot", args.robot, "--duration", "40"])
        time.sleep(1.0)
    be = Backend(args.endpoint, args.robot)
    check("bridge liveliness token seen", wait_for(lambda: be.bridge_alive, 5))
    check("status and joint state arrive", wait_for(lambda: be.status and be.state, 5))
    check("backend seen alive", wait_for(lambda: be.st()["backend_alive"], 1))
    check("holding before any command", be.st()["state"] == B.STATE_HOLDING
          and be.state["motion"] == B.MOTION_HOLDING)
    check("last_command_seq -1 before the first", be.state["last_command_seq"] == -1,
          be.state["last_command_seq"])

    # --- rates over one second
    with be.lock:
        c0 = dict(be.counts)
    time.sleep(1.0)
    with be.lock:
        rate = {k: be.counts.get(k, 0) - c0.get(k, 0) for k in be.counts}
    check("heartbeat/bridge ~50 Hz", 45 <= rate["heartbeat/bridge"] <= 55, rate["heartbeat/bridge"])
    check("status ~10 Hz", 9 <= rate["status"] <= 13, rate["status"])
    check("state/joints >= 100 Hz", rate["state/joints"] >= 150, rate["state/joints"])
    check("joint_loop_hz ~200", 180 <= be.st()["joint_loop_hz"] <= 210, be.st()["joint_loop_hz"])
    check("no seq gaps", not any(k.startswith("gaps/") for k in be.counts), be.counts)

    # --- following, with the bridge's speed limit and a command's lower cap
    t1 = [0.5, 1.0, 5.0, 1.0, -1.0]
    be.streaming = (t1, (0.0,) * 5)
    check("follows the command", wait_for(lambda: near(be.pos(), t1), 1.5), be.pos())
    check("motion FOLLOWING, state OK", be.state["motion"] == B.MOTION_FOLLOWING
          and be.st()["state"] == B.STATE_OK)
    check("speed within the bridge's limits",
          all(v <= s + 1e-6 for v, s in zip(be.max_speed, B.ToyJoints.SPEED)), be.max_speed)
    be.max_speed = [0.0] * 5
    be.streaming = ([0.5, 1.0, 20.0, 1.0, -1.0], (0.0, 0.0, 2.0, 0.0, 0.0))
    time.sleep(0.5)
    check("velocity_limit caps insertion at 2 mm/s", 0.5 < be.max_speed[2] <= 2.0 + 1e-6,
          be.max_speed[2])

    # --- watchdog: stop commanding mid-motion
    trips, nf = be.st()["watchdog_trips"], len(be.faults)
    be.streaming = ([0.5, 1.0, 80.0, 1.0, -1.0], (0.0,) * 5)
    time.sleep(0.5)
    be.streaming = None
    t_stop, p_stop = time.monotonic(), be.pos()
    check("watchdog holds", wait_for(lambda: be.state["motion"] == B.MOTION_HOLDING, 0.5))
    t_hold = time.monotonic() - t_stop
    check("watchdog within ~100 ms", 0.06 <= t_hold <= 0.2, "%.3f s" % t_hold)
    p1 = be.pos()
    time.sleep(0.3)
    check("position frozen on hold", near(p1, be.pos()) and be.pos()[2] - p_stop[2] < 2.0,
          (p_stop[2], p1[2]))
    check("watchdog_trips + 1", be.st()["watchdog_trips"] == trips + 1)
    check("watchdog_hold fault raised (warning)", any(
        f["code"] == "watchdog_hold" and f["active"] and f["severity"] == B.SEVERITY_WARNING
        for f in be.faults[nf:]))
    check("watchdog_hold in active_faults", "watchdog_hold" in be.st()["active_faults"])
    be.streaming = ([0.5, 1.0, 10.0, 1.0, -1.0], (0.0,) * 5)
    check("resumes on the next command", wait_for(lambda: be.state["motion"] == 0, 0.3))
    check("watchdog_hold cleared",
          wait_for(lambda: "watchdog_hold" not in be.st()["active_faults"], 0.3))
    check("its clear is an info event", any(
        f["code"] == "watchdog_hold" and not f["active"] and f["severity"] == B.SEVERITY_INFO
        for f in be.faults[nf:]))

    # --- E-stop
    be.streaming = ([0.5, 1.0, 60.0, 1.0, -1.0], (0.0,) * 5)
    time.sleep(0.3)
    rej, nf = be.st()["rejected_estop"], len(be.faults)
    be.estop(True)
    check("E-stop stops", wait_for(lambda: be.state["motion"] == B.MOTION_STOPPED, 0.1))
    check("state ESTOP", wait_for(lambda: be.st()["state"] == B.STATE_ESTOP, 0.1))
    check("estop fault (error)", any(f["code"] == "estop" and f["active"]
                                     and f["severity"] == B.SEVERITY_ERROR for f in be.faults[nf:]))
    p1 = be.pos()
    with be.lock:
        n_status = be.counts["status"]
    time.sleep(0.5)
    with be.lock:
        n_status = be.counts["status"] - n_status
    check("E-stop refuses motion", near(p1, be.pos()), (p1[2], be.pos()[2]))
    check("commands counted as rejected_estop", be.st()["rejected_estop"] - rej >= 20,
          be.st()["rejected_estop"] - rej)
    check("status not sent per counter change (~10 Hz)", n_status <= 7, n_status)
    rejected = [f for f in be.faults[nf:] if f["code"] == "command_rejected"]
    check("command_rejected: events, at most 1/s", 1 <= len(rejected) <= 2
          and not any(f["active"] for f in rejected), len(rejected))
    check("command_rejected never in active_faults",
          "command_rejected" not in be.st()["active_faults"])
    be.streaming = None
    time.sleep(0.2)
    be.estop(False)
    check("reset: holding, not stopped",
          wait_for(lambda: be.state["motion"] == B.MOTION_HOLDING, 0.2))
    time.sleep(0.3)
    check("after reset nothing moves without a command", near(p1, be.pos()))
    be.command([0.5, 1.0, 10.0, 1.0, -1.0])
    check("moves on a new command after reset", wait_for(lambda: be.pos()[2] < p1[2] - 0.5, 0.2))

    # --- bad payloads: counted, never acted on
    time.sleep(0.3)
    s0 = be.st()
    with open(os.path.join(HERE, "..", "..", "shared", "vectors", "invalid.json")) as f:
        invalid = [bytes.fromhex(v["cdr_hex"]) for v in json.load(f)["vectors"]]
    for raw in invalid + [b"garbage", b"\x00\x01\x00\x00" + b"\xff" * 200]:
        be.put(be.key("cmd/joints"), raw)
    be.put(be.key("heartbeat/backend"), b"not a heartbeat")
    be.command([math.nan, 0, 10, 0, 0])
    be.command([0, 0, 10, 0, math.inf])
    last = be.header("cmd/joints")
    be.command([0, 0, 30, 0, 0], header=last)                   # accepted (moves toward 30)
    be.command([0, 0, 40, 0, 0], header=dict(last))            # same seq: stale
    be.command([0, 0, 40, 0, 0], header=dict(be.header("cmd/joints"), stamp_ns=0))  # old stamp
    be.command([0, 0, 40, 0, 0], version=2)                     # key of another version
    be.command([0, 0, 40, 0, 0], header=dict(be.header("cmd/joints"), protocol_version=2))
    time.sleep(0.05)  # (before the watchdog replaces the target by the hold position)
    check("good command's target, not the bad ones'", be.state["target"][2] == 30.0
          and be.state["last_command_seq"] == last["seq"], be.state["target"])
    time.sleep(0.25)
    s1 = be.st()
    d = {k: s1[k] - s0[k] for k in B.BridgeCore.COUNTERS}
    # the 0xff-filled payload decodes (its protocol_minor 0xffff is newer than ours, so the
    # trailing bytes are ignored), then fails check 3: protocol_version 0xffff
    check("malformed counted", d["rejected_malformed"] == len(invalid) + 2, d)
    check("non-finite counted", d["rejected_nonfinite"] == 2)
    check("stale counted", d["rejected_stale"] == 2)
    check("version counted", d["rejected_version"] == 3)
    check("only the good one accepted", d["commands_accepted"] == 1)
    check("command_rejected fault", any(f["code"] == "command_rejected" for f in be.faults))

    # --- clamping
    be.command([0, 0, 500, 0, 0])
    time.sleep(0.05)
    check("target clamped to the joint limit", be.state["target"][2] == 100.0, be.state["target"])
    check("clamped_to_limits + 1", be.st()["clamped_to_limits"] == s1["clamped_to_limits"] + 1)
    time.sleep(0.2)

    # --- only a readable v1 E-stop resets: undecodable / other-version ones engage
    for name, counter, raw_put in [
            ("undecodable", "rejected_malformed",
             lambda: be.put(be.key("cmd/estop"), b"\x00\x01\x00\x00junk")),
            ("v2 key, engage false", "rejected_version", lambda: be.estop(False, version=2)),
            ("protocol_version 2, engage false", "rejected_version",
             lambda: be.estop(False, header=dict(be.header("cmd/estop"), protocol_version=2)))]:
        n = be.st()[counter]
        raw_put()
        check("%s E-stop engages" % name,
              wait_for(lambda: be.st()["state"] == B.STATE_ESTOP, 0.2))
        check("  and is counted as %s" % counter, be.st()[counter] == n + 1)
        be.estop(False)
        check("  v1 reset", wait_for(lambda: be.st()["state"] == B.STATE_HOLDING, 0.2))

    # --- backend lost: heartbeats stop while commands keep coming (a hung control loop)
    be.streaming = ([0.0, 0.0, 20.0, 0.0, 0.0], (0.0,) * 5)
    check("following again", wait_for(lambda: be.state["motion"] == 0, 0.3))
    nf = len(be.faults)
    be.heartbeats = False
    check("no heartbeat -> hold", wait_for(lambda: be.state["motion"] == B.MOTION_HOLDING, 0.3))
    check("backend_alive false", wait_for(lambda: not be.st()["backend_alive"], 0.2))
    check("backend_lost fault (warning)", any(
        f["code"] == "backend_lost" and f["active"] and f["severity"] == B.SEVERITY_WARNING
        for f in be.faults[nf:]))
    p1 = be.pos()
    time.sleep(0.3)
    check("holds while lost", near(p1, be.pos()))
    be.heartbeats = True
    check("heartbeat back -> follows", wait_for(lambda: be.state["motion"] == 0, 0.3))
    check("backend_lost cleared",
          wait_for(lambda: "backend_lost" not in be.st()["active_faults"], 0.3))
    # heartbeats that fail the checks (protocol_version 2) do not count
    ver = be.st()["rejected_version"]
    be.heartbeats = "bad"
    check("invalid heartbeats -> hold", wait_for(lambda: be.state["motion"] == 1, 0.3))
    check("  and are counted", wait_for(lambda: be.st()["rejected_version"] >= ver + 5, 0.3))
    be.heartbeats = True
    check("valid heartbeats -> follows", wait_for(lambda: be.state["motion"] == 0, 0.3))

    # --- backend lost: liveliness token gone
    trips = be.st()["watchdog_trips"]
    be.token.undeclare()
    check("token gone -> hold", wait_for(lambda: be.state["motion"] == B.MOTION_HOLDING, 0.5))
    check("token gone -> backend_alive false", wait_for(lambda: not be.st()["backend_alive"], 0.3))
    # a restarted backend: new token, seq from 0 again
    be.streaming = None
    time.sleep(0.3)
    check("no watchdog trip while holding already", be.st()["watchdog_trips"] == trips)
    acc = be.st()["commands_accepted"]
    be.token = be.session.liveliness().declare_token(be.key("alive/backend"))
    time.sleep(0.1)
    be.seq["cmd/joints"] = 0
    be.streaming = ([0.0, 0.0, 25.0, 0.0, 0.0], (0.0,) * 5)
    check("restarted backend (seq from 0) followed", wait_for(lambda: be.state["motion"] == 0, 0.5))
    time.sleep(0.2)
    check("its commands accepted", be.st()["commands_accepted"] >= acc + 5,
          be.st()["commands_accepted"] - acc)
    be.streaming = None

    if proc:
        proc.terminate()
        proc.wait(10)
        check("bridge token vanishes on exit", wait_for(lambda: not be.bridge_alive, 2))
    be.running = False
    time.sleep(0.1)
    be.session.close()
    print("%d failures" % len(FAILS) if FAILS else "all checks passed")
    sys.exit(1 if FAILS else 0)


if __name__ == "__main__":
    main()
