#!/usr/bin/env python3
"""Minimal octscan robot bridge: a template for a lab connecting its own robot.

It speaks protocol v1 of shared/PROTOCOL.md with nothing but the Python standard library and
zenoh (eclipse-zenoh 1.x). The robot is a toy: five joints x = [rotation_rad, bending_tendon_mm,
insertion_mm, q_c1_mm, q_c2_mm] under position control at 200 Hz. A real lab replaces the
ToyJoints class by its motor drivers and keeps the rest (codec, safety logic, streams).

    python bridge.py --endpoint tcp/127.0.0.1:7447 --robot myrobot [--duration S]
    python bridge.py --zenoh-config ../../configs/zenoh/bridge-client.json5 --robot myrobot
    python bridge.py --selftest [--vectors DIR]      # codec against shared/vectors/*.json
"""
import argparse
import glob
import json
import math
import os
import re
import signal
import struct
import sys
import threading
import time

PROTOCOL_VERSION = 1  # the major version: keys are octscan/v1/...
PROTOCOL_MINOR = 0    # fields this bridge knows; newer minors may append fields we ignore

# ---------------------------------------------------------------------------------------------
# Message schemas: the fields of shared/octscan_msgs/msg/*.msg, in order (constants are below).
# ---------------------------------------------------------------------------------------------
SCHEMAS = {
    "Envelope": "uint16 protocol_version, uint16 protocol_minor, uint64 seq, int64 stamp_ns",
    "JointCommand": "Envelope header, float64[5] position, float64[5] velocity_limit",
    "JointState": "Envelope header, float64[5] position, float64[5] velocity, float64[5] target,"
                  " uint64 last_command_seq, uint8 motion",
    "EStop": "Envelope header, bool engage, string reason",
    "Heartbeat": "Envelope header, string sender, float64 period_s",
    "BridgeStatus": "Envelope header, string bridge_name, string time_mode, uint8 state,"
                    " bool backend_alive, int64 sim_time_ns, uint64 commands_accepted,"
                    " uint64 rejected_malformed, uint64 rejected_version,"
                    " uint64 rejected_nonfinite,"
                    " uint64 rejected_estop, uint64 rejected_stale, uint64 clamped_to_limits,"
                    " uint64 watchdog_trips, float64 joint_loop_hz, float64 camera_hz,"
                    " float64 oct_hz, string[] active_faults",
    "Fault": "Envelope header, string code, uint8 severity, bool active, string message",
    # Not used by a real robot's bridge, but part of the protocol (and of the vectors):
    "EndoscopeFrame": "Envelope header, string encoding, uint32 width_px, uint32 height_px,"
                      " float64 fx_px, float64 fy_px, float64 cx_px, float64 cy_px,"
                      " float64[5] distortion, uint8[] data",
    "BScan": "Envelope header, string encoding, uint32 a_lines, uint32 depth_samples,"
             " float64 start_radius_mm, float64 depth_pixel_mm, uint8[] data",
    "GroundTruth": "Envelope header, float64[5] q_true, float64[3] probe_position_c0_mm,"
                   " float64[9] probe_rotation_c0, float64[3] camera_position_c0_mm,"
                   " float64[3] tissue_normal_c0, float64[3] tissue_point_c0_mm, float64 gap_mm,"
                   " float64 penetration_mm, uint8 contact_state, float64[4] marker_uv_px,"
                   " float64[2] marker_visible_fraction, uint64 frame_seq, uint64 bscan_seq",
    "SimStepRequest": "Envelope header, int64 advance_ns, int64 after_command_seq",
    "SimStepReply": "Envelope header, bool ok, string error, int64 sim_time_ns,"
                    " uint64 joint_state_seq, uint64 frame_seq, uint64 bscan_seq,"
                    " uint64 truth_seq, uint32 frames_published, uint32 bscans_published",
}
MOTION_FOLLOWING, MOTION_HOLDING, MOTION_STOPPED = 0, 1, 2            # JointState.motion
STATE_OK, STATE_HOLDING, STATE_ESTOP, STATE_FAULT = 0, 1, 2, 3        # BridgeStatus.state
SEVERITY_INFO, SEVERITY_WARNING, SEVERITY_ERROR = 0, 1, 2             # Fault.severity


def _parse_schema(spec):
    """'float64[5] x, ...' -> [(name, base_type, count)]; count None: scalar, -1: T[], N: T[N]."""
    fields = []
    for item in spec.split(","):
        typ, name = item.split()
        count = None
        if typ.endswith("]"):
            typ, n = typ[:-1].split("[")
            count = int(n) if n else -1
        fields.append((name, typ, count))
    return fields


FIELDS = {name: _parse_schema(spec) for name, spec in SCHEMAS.items()}
# struct codes of the primitives; a primitive is aligned to its own size (PROTOCOL.md section 3)
PRIMS = {"bool": "B", "uint8": "B", "int8": "b", "uint16": "H", "int16": "h", "uint32": "I",
         "int32": "i", "uint64": "Q", "int64": "q", "float32": "f", "float64": "d"}
ENCAPSULATION = b"\x00\x01\x00\x00"  # plain CDR, little-endian


# ---------------------------------------------------------------------------------------------
# CDR codec (PROTOCOL.md section 3). Alignment counts from the byte after the 4-byte
# encapsulation header, hence the "- 4" in both align() methods.
# ---------------------------------------------------------------------------------------------
class CdrError(ValueError):
    """A payload that must be rejected as malformed (rejected_malformed)."""


class _Writer:
    def __init__(self):
        self.buf = bytearray(ENCAPSULATION)

    def align(self, n):
        self.buf += b"\x00" * ((-(len(self.buf) - 4)) % n)

    def prim(self, typ, value):
        code = PRIMS[typ]
        self.align(struct.calcsize(code))
        self.buf += struct.pack("<" + code, int(value) if typ == "bool" else value)

    def string(self, s):
        raw = s.encode("utf-8") + b"\x00"   # the length counts the terminating NUL
        self.prim("uint32", len(raw))
        self.buf += raw


class _Reader:
    def __init__(self, data):
        self.data, self.pos = data, 4

    def align(self, n):
        self.pos += (-(self.pos - 4)) % n

    def take(self, n):
        if n < 0 or self.pos + n > len(self.data):
            raise CdrError("payload too short")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def prim(self, typ):
        code = PRIMS[typ]
        size = struct.calcsize(code)
        self.align(size)
        (value,) = struct.unpack("<" + code, self.take(size))
        if typ == "bool":
            if value not in (0, 1):
                raise CdrError("bool byte %d" % value)
            value = bool(value)
        return value

    def count(self):
        n = self.prim("uint32")
        if n > len(self.data) - self.pos:  # every element takes >= 1 byte: reject early
            raise CdrError("count %d larger than the payload" % n)
        return n

    def string(self):
        raw = self.take(self.count())
        if not raw or raw[-1] != 0:
            raise CdrError("string without its NUL")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError("string not UTF-8") from None


def _write_fields(w, msg_type, values):
    for name, typ, count in FIELDS[msg_type]:
        v = values[name]
        if typ in FIELDS:                       # nested message: its fields in place
            _write_fields(w, typ, v)
        elif count == -1 and typ == "uint8":    # uint8[]: count, then raw bytes
            w.prim("uint32", len(v))
            w.buf += bytes(v)
        elif count is not None:                 # T[N] (no count) or T[] (count first)
            if count == -1:
                w.prim("uint32", len(v))
            elif len(v) != count:
                raise ValueError("%s needs %d elements" % (name, count))
            for item in v:
                w.string(item) if typ == "string" else w.prim(typ, item)
        elif typ == "string":
            w.string(v)
        else:
            w.prim(typ, v)


def _read_fields(r, msg_type):
    out = {}
    for name, typ, count in FIELDS[msg_type]:
        if typ in FIELDS:
            out[name] = _read_fields(r, typ)
        elif count == -1 and typ == "uint8":
            out[name] = bytes(r.take(r.count()))
        elif count is not None:
            n = r.count() if count == -1 else count
            out[name] = [r.string() if typ == "string" else r.prim(typ) for _ in range(n)]
        elif typ == "string":
            out[name] = r.string()
        else:
            out[name] = r.prim(typ)
    return out


def encode(msg_type, values):
    """Fields (a dict, nested dict for the header, bytes for uint8[]) -> CDR payload."""
    w = _Writer()
    _write_fields(w, msg_type, values)
    return bytes(w.buf)


def decode(msg_type, payload):
    """CDR payload -> fields; raises CdrError on everything section 4 calls malformed."""
    data = bytes(payload)
    if len(data) < 4 or data[:2] != ENCAPSULATION[:2]:
        raise CdrError("not little-endian plain CDR (encapsulation %s)" % data[:4].hex())
    r = _Reader(data)
    out = _read_fields(r, msg_type)
    rest = data[r.pos:]
    # Up to 3 zero bytes may pad the end (some CDR writers align the size to 4); more is
    # malformed, unless the sender's minor version is newer: minors append fields we ignore.
    minor = out["header"]["protocol_minor"] if "header" in out else out.get("protocol_minor", 0)
    if (len(rest) > 3 or any(rest)) and minor <= PROTOCOL_MINOR:
        raise CdrError("%d trailing bytes" % len(rest))
    return out


def peek_version(payload):
    """header.protocol_version without decoding the rest (its layout may differ in vN)."""
    data = bytes(payload)
    if len(data) >= 6 and data[:2] == ENCAPSULATION[:2]:
        return struct.unpack_from("<H", data, 4)[0]
    return None


def selftest(vectors_dir):
    """Run the codec against every shared/vectors file; returns the number of failures."""
    def from_json(msg_type, fields):  # uint8[] travels as hex in the vectors
        out = dict(fields)
        for name, typ, count in FIELDS[msg_type]:
            if typ in FIELDS:
                out[name] = from_json(typ, fields[name])
            elif typ == "uint8" and count == -1:
                out[name] = bytes.fromhex(fields[name])
        return out

    failures, checked = 0, 0
    for path in sorted(glob.glob(os.path.join(vectors_dir, "*.json"))):
        with open(path) as f:
            doc = json.load(f)
        for v in doc["vectors"]:
            msg_type = v.get("message", doc.get("message")).split("/")[-1]
            payload, checked = bytes.fromhex(v["cdr_hex"]), checked + 1
            label = "%s %s" % (os.path.basename(path), v.get("why", msg_type))
            if "fields" not in v:            # invalid.json: must be rejected
                try:
                    decode(msg_type, payload)
                    failures += 1
                    print("FAIL  %s: accepted" % label)
                except CdrError as e:
                    print("ok    %s: rejected (%s)" % (label, e))
                continue
            want = from_json(msg_type, v["fields"])
            try:
                got, again = decode(msg_type, payload), encode(msg_type, want)
            except (CdrError, ValueError, struct.error) as e:
                got, again = e, b""
            ok = got == want and again == payload
            failures += not ok
            print("ok    %s: decodes and re-encodes (%d bytes)" % (label, len(payload)) if ok else
                  "FAIL  %s: decoded %r, re-encoded %s" % (label, got, again.hex()))
    print("%d vectors, %d failures" % (checked, failures))
    return failures if checked else 1


# ---------------------------------------------------------------------------------------------
# The robot. REPLACE THIS CLASS by your motor drivers: step() sends targets to the drives and
# reads back the encoders, stop() is your drives' quick stop.
# ---------------------------------------------------------------------------------------------
class ToyJoints:
    """Five ideal joints x = [rotation_rad, bending_tendon_mm, insertion_mm, q_c1_mm, q_c2_mm]
    that move toward a target at a bounded speed (no dynamics, no acceleration limit)."""
    LOWER = [-math.pi, -3.0, 0.0, -5.0, -5.0]
    UPPER = [math.pi, 3.0, 100.0, 5.0, 5.0]
    SPEED = [1.0, 2.0, 10.0, 3.0, 3.0]  # the bridge's own limits [rad/s, mm/s, ...]

    def __init__(self):
        self.position = [0.0] * 5
        self.velocity = [0.0] * 5

    def step(self, target, speed, dt):
        """Advance by dt seconds toward target, each joint at most at speed[i]."""
        for i in range(5):
            err = target[i] - self.position[i]
            move = max(-speed[i] * dt, min(speed[i] * dt, err))
            self.position[i] += move
            self.velocity[i] = move / dt if dt > 0 else 0.0

    def stop(self):
        self.velocity = [0.0] * 5


# ---------------------------------------------------------------------------------------------
# The bridge: zenoh streams + the robot-side safety of PROTOCOL.md section 6.
# ---------------------------------------------------------------------------------------------
class Bridge:
    LOOP_HZ = 200.0           # position loop and JointState rate (protocol: >= 100 Hz)
    HEARTBEAT_HZ = 50.0
    STATUS_HZ = 10.0
    TIMEOUT_S = 0.100         # command watchdog and backend heartbeat timeout
    COUNTERS = ["commands_accepted", "rejected_malformed", "rejected_version",
                "rejected_nonfinite", "rejected_estop", "rejected_stale",
                "clamped_to_limits", "watchdog_trips"]

    def __init__(self, robot, endpoint, zenoh_config=None):
        import zenoh  # imported here so that --selftest runs without zenoh
        self.zenoh, self.robot = zenoh, robot
        self.joints = ToyJoints()
        self.lock = threading.Lock()  # zenoh calls the handlers on its own threads
        self.counters = dict.fromkeys(self.COUNTERS, 0)
        self.faults = {}              # active faults: code -> (severity, message)
        self.pending_faults = []      # Fault events for the loop thread to publish
        self.seq = {}                 # per-key sequence numbers of what we publish
        self.estop = False
        self.armed = False            # an accepted command is to be followed
        self.target = list(self.joints.position)  # the last accepted command's (clamped) target
        self.hold = list(self.joints.position)    # where we stand while not following
        self.speed = list(ToyJoints.SPEED)
        self.last_cmd = None          # (seq, stamp_ns) of the last accepted command
        self.last_cmd_time = None     # monotonic time of it, for the watchdog
        self.last_hb_time = None      # monotonic time of the last valid backend heartbeat
        self.backend_tokens = 0       # live backend liveliness tokens
        self.backend_alive = self.backend_seen = False
        self.motion, self.state = MOTION_HOLDING, STATE_HOLDING
        self.status_dirty = True
        self.loop_hz = 0.0

        if zenoh_config:  # e.g. configs/zenoh/bridge-client.json5, to go through a router
            conf = zenoh.Config.from_file(zenoh_config)
        else:             # PROTOCOL.md section 1: peer, listening, no multicast scouting
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("scouting/gossip/enabled", "false")
        self.session = zenoh.open(conf)
        P, CC = zenoh.Priority, zenoh.CongestionControl
        # QoS of keys.json: sensors/state drop when congested (old data is worthless), faults block
        qos = {"state/joints": (P.INTERACTIVE_HIGH, CC.DROP),
               "heartbeat/bridge": (P.REAL_TIME, CC.DROP),
               "status": (P.INTERACTIVE_HIGH, CC.DROP), "fault": (P.INTERACTIVE_HIGH, CC.BLOCK)}
        self.pubs = {s: self.session.declare_publisher(
            self.key(s), priority=p, congestion_control=c, reliability=zenoh.Reliability.RELIABLE)
            for s, (p, c) in qos.items()}
        # Subscribe across versions (`*`) so that a v2 key is seen, counted as rejected_version,
        # and, for an E-stop, still stops the robot (section 5, EStop).
        any_version = "octscan/*/%s/" % robot
        self.subs = [self.session.declare_subscriber(any_version + "cmd/joints", self.on_command),
                     self.session.declare_subscriber(any_version + "cmd/estop", self.on_estop),
                     self.session.declare_subscriber(any_version + "heartbeat/backend",
                                                     self.on_heartbeat),
                     self.session.liveliness().declare_subscriber(
                         self.key("alive/backend"), self.on_backend_token, history=True)]
        self.token = self.session.liveliness().declare_token(self.key("alive/bridge"))

    def key(self, suffix):
        return "octscan/v%d/%s/%s" % (PROTOCOL_VERSION, self.robot, suffix)

    # -- publishing (called from the loop thread only) ------------------------------------------
    def publish(self, suffix, msg_type, fields):
        seq = self.seq.get(suffix, 0)  # per key, from 0
        self.seq[suffix] = seq + 1
        fields["header"] = {"protocol_version": PROTOCOL_VERSION, "protocol_minor": PROTOCOL_MINOR,
                            "seq": seq, "stamp_ns": time.time_ns()}
        self.pubs[suffix].put(encode(msg_type, fields))

    def set_fault(self, code, active, severity=SEVERITY_WARNING, message=""):
        """Raise or clear a fault: an event on `fault` and a status update, only on change."""
        if active == (code in self.faults):
            return
        if active:
            self.faults[code] = (severity, message)
        else:
            severity, _ = self.faults.pop(code)
            message = "cleared"
        self.pending_faults.append({"code": code, "severity": severity, "active": active,
                                    "message": message})
        self.status_dirty = True

    def reject(self, counter, why, is_command=True):
        """Count a rejected payload; never act on it."""
        self.counters[counter] += 1
        if is_command:
            self.set_fault("command_rejected", True, SEVERITY_WARNING, why)

    # -- inputs (zenoh threads) ------------------------------------------------------------------
    def _version_ok(self, sample, is_command=True):
        """Key of version v1 and header.protocol_version 1; otherwise count rejected_version."""
        key_version = str(sample.key_expr).split("/")[1]
        version = peek_version(sample.payload.to_bytes())
        if key_version != "v%d" % PROTOCOL_VERSION or version not in (None, PROTOCOL_VERSION):
            self.reject("rejected_version",
                        "protocol version %s on %s" % (version, sample.key_expr), is_command)
            return False
        return True

    def on_command(self, sample):
        with self.lock:
            try:
                if not self._version_ok(sample):
                    return
                cmd = decode("JointCommand", sample.payload.to_bytes())
                seq, stamp = cmd["header"]["seq"], cmd["header"]["stamp_ns"]
                if self.estop:
                    return self.reject("rejected_estop", "E-stop engaged: command %d refused" % seq)
                if not all(map(math.isfinite, cmd["position"] + cmd["velocity_limit"])):
                    return self.reject("rejected_nonfinite", "non-finite value in command %d" % seq)
                if self.last_cmd and (seq <= self.last_cmd[0] or stamp < self.last_cmd[1]):
                    return self.reject("rejected_stale", "stale command %d" % seq)
                self.accept(cmd)
            except CdrError as e:
                self.reject("rejected_malformed", "malformed command: %s" % e)
            except Exception as e:  # never crash on input (section 6.5)
                self.reject("rejected_malformed", "command handler: %r" % e)

    def accept(self, cmd):
        lo, hi = ToyJoints.LOWER, ToyJoints.UPPER
        target = [min(max(x, lo[i]), hi[i]) for i, x in enumerate(cmd["position"])]
        if target != cmd["position"]:
            self.counters["clamped_to_limits"] += 1  # one per command, not per joint
        # velocity_limit 0 = our own limit; a command may slow a joint, never speed it up.
        # abs(): a negative cap is not defined by the protocol; read it as a magnitude.
        self.speed = [min(abs(v), s) if v else s
                      for v, s in zip(cmd["velocity_limit"], ToyJoints.SPEED)]
        self.target = target
        self.last_cmd = (cmd["header"]["seq"], cmd["header"]["stamp_ns"])
        self.last_cmd_time = time.monotonic()
        self.armed = True
        self.counters["commands_accepted"] += 1
        self.set_fault("command_rejected", False)
        self.set_fault("watchdog_hold", False)  # "resume on the next valid command"

    def on_estop(self, sample):
        with self.lock:
            try:
                if not self._version_ok(sample):
                    return self.engage("E-stop on another protocol version: engaged anyway")
                msg = decode("EStop", sample.payload.to_bytes())
            except Exception as e:  # an E-stop we cannot read still stops the robot
                self.reject("rejected_malformed", "malformed E-stop: %s" % e)
                return self.engage("undecodable E-stop: engaged anyway")
            if msg["engage"]:
                self.engage(msg["reason"] or "E-stop")
            elif self.estop:
                self.estop = self.armed = False  # after a reset nothing moves until a new command
                self.set_fault("estop", False)

    def engage(self, reason):
        """Stop at once (here, in the handler, not at the next loop tick) and latch."""
        self.joints.stop()  # a real bridge calls its drives' quick stop here
        self.estop, self.armed = True, False
        self.hold = list(self.joints.position)
        self.set_fault("estop", True, SEVERITY_ERROR, reason)

    def on_heartbeat(self, sample):
        with self.lock:
            try:
                if self._version_ok(sample, is_command=False):
                    decode("Heartbeat", sample.payload.to_bytes())
                    self.last_hb_time = time.monotonic()
            except Exception:
                self.reject("rejected_malformed", "", is_command=False)

    def on_backend_token(self, sample):
        with self.lock:
            if sample.kind == self.zenoh.SampleKind.PUT:
                self.backend_tokens += 1
            else:
                self.backend_tokens = max(0, self.backend_tokens - 1)
            # A backend that comes (back) counts its seq from 0: forget the last one's seq.
            self.last_cmd = None

    # -- the loop (main thread) -----------------------------------------------------------------
    def update_safety(self, now):
        """Watchdog, backend presence and the resulting motion/state (section 6.2-6.4)."""
        hb_fresh = self.last_hb_time is not None and now - self.last_hb_time <= self.TIMEOUT_S
        alive = self.backend_tokens > 0 and hb_fresh
        if alive != self.backend_alive:
            self.backend_alive, self.status_dirty = alive, True
            if alive:
                self.backend_seen = True
            # "lost" needs to have been there: a bridge waiting for its first backend just holds
            self.set_fault("backend_lost", not alive and self.backend_seen, SEVERITY_WARNING,
                           "backend liveliness token gone or no heartbeat for 100 ms: holding")
        if self.armed and not self.estop and now - self.last_cmd_time > self.TIMEOUT_S:
            self.armed = False
            self.counters["watchdog_trips"] += 1
            self.set_fault("watchdog_hold", True, SEVERITY_WARNING,
                           "no valid command for 100 ms: holding position")
        motion = (MOTION_STOPPED if self.estop else
                  MOTION_FOLLOWING if self.armed and alive else MOTION_HOLDING)
        if motion != MOTION_FOLLOWING and self.motion == MOTION_FOLLOWING:
            self.hold = list(self.joints.position)  # hold where we are now, not at the target
        state = {MOTION_STOPPED: STATE_ESTOP, MOTION_HOLDING: STATE_HOLDING}.get(motion, STATE_OK)
        if (motion, state) != (self.motion, self.state):
            self.motion, self.state, self.status_dirty = motion, state, True

    def status_fields(self):
        return dict(self.counters, bridge_name=self.robot, time_mode="realtime", state=self.state,
                    backend_alive=self.backend_alive, sim_time_ns=time.time_ns(),
                    joint_loop_hz=self.loop_hz, camera_hz=0.0, oct_hz=0.0,
                    active_faults=sorted(self.faults))

    def run(self, duration=None):
        period = 1.0 / self.LOOP_HZ
        hb_every = round(self.LOOP_HZ / self.HEARTBEAT_HZ)
        status_every = round(self.LOOP_HZ / self.STATUS_HZ)
        start = last = next_tick = time.monotonic()
        tick, window_start, window_ticks = 0, start, 0
        while duration is None or last - start < duration:
            now = time.monotonic()
            dt, last = min(now - last, 4 * period), now  # a late tick must not jump the joints
            with self.lock:
                self.update_safety(now)
                tracked = self.target if self.motion == MOTION_FOLLOWING else self.hold
                self.joints.step(tracked, self.speed, dt)  # holding = tracking the hold position
                state = {"position": list(self.joints.position),
                         "velocity": list(self.joints.velocity), "target": list(tracked),
                         "last_command_seq": self.last_cmd[0] if self.last_cmd else 0,
                         "motion": self.motion}
                faults, self.pending_faults = self.pending_faults, []
                status = None
                if self.status_dirty or tick % status_every == 0:
                    status, self.status_dirty = self.status_fields(), False
            # publish outside the lock: a blocking put must not stall the command handlers
            self.publish("state/joints", "JointState", state)
            for fault in faults:
                self.publish("fault", "Fault", fault)
            if status:
                self.publish("status", "BridgeStatus", status)
            if tick % hb_every == 0:
                self.publish("heartbeat/bridge", "Heartbeat",
                             {"sender": "bridge", "period_s": 1.0 / self.HEARTBEAT_HZ})
            tick, window_ticks = tick + 1, window_ticks + 1
            if now - window_start >= 1.0:  # measured loop rate over the last second
                self.loop_hz = window_ticks / (now - window_start)
                window_start, window_ticks = now, 0
            next_tick += period
            time.sleep(max(0.0, next_tick - time.monotonic()))
            if time.monotonic() - next_tick > 0.1:
                next_tick = time.monotonic()  # after a long stall, do not try to catch up

    def close(self):
        self.token.undeclare()  # the backend sees the bridge leave at once
        self.session.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--endpoint", default="tcp/127.0.0.1:7447", help="zenoh endpoint to listen on")
    ap.add_argument("--robot", default="myrobot", help="robot name in octscan/v1/<robot>/...")
    ap.add_argument("--zenoh-config", help="zenoh config file (replaces --endpoint)")
    ap.add_argument("--duration", type=float, help="exit after S seconds (default: run forever)")
    ap.add_argument("--selftest", action="store_true", help="check the codec against the vectors")
    ap.add_argument("--vectors", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                      "..", "..", "shared", "vectors"))
    args = ap.parse_args()
    if args.selftest:
        sys.exit(1 if selftest(args.vectors) else 0)
    if not re.fullmatch(r"[a-z0-9_]+", args.robot):
        ap.error("--robot: lower-case letters, digits and _ only (PROTOCOL.md section 1)")
    bridge = Bridge(args.robot, args.endpoint, args.zenoh_config)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # SIGTERM too: close the session cleanly
    print("bridge %s listening on %s" % (bridge.key(""), args.endpoint), flush=True)
    try:
        bridge.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bridge.close()


if __name__ == "__main__":
    main()
