#!/usr/bin/env python3
"""Minimal octscan robot bridge: a template for a lab connecting its own robot.

It speaks protocol v1 of shared/PROTOCOL.md with nothing but the Python standard library and
zenoh (eclipse-zenoh 1.x). The robot is a toy: five joints x = [rotation_rad, bending_tendon_mm,
insertion_mm, q_c1_mm, q_c2_mm] under position control at 200 Hz. A real lab replaces the
ToyJoints class by its motor drivers and keeps the rest (codec, safety logic, streams).

    python bridge.py --endpoint tcp/127.0.0.1:7447 --robot myrobot [--duration S]
    python bridge.py --zenoh-config ../../configs/zenoh/bridge-client.json5 --robot myrobot
    python bridge.py --selftest [--vectors DIR]   # codec and behaviour against shared/vectors/

Layout: the CDR codec (encode/decode), ToyJoints (the robot), BridgeCore (the checks of
section 4 and the safety of section 6, no network: what --selftest replays commands.json into)
and ZenohBridge (session, streams and the 200 Hz loop around a BridgeCore).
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
PROTOCOL_MINOR = 2    # what it knows (1: Hold, FaultAck, the command-loss latch; 2: cmd/stop)

# ---------------------------------------------------------------------------------------------
# Message schemas: the fields of shared/octscan_msgs/msg/*.msg, in order (constants are below).
SCHEMAS = {
    "Envelope": "uint16 protocol_version, uint16 protocol_minor, uint64 seq, int64 stamp_ns",
    "JointCommand": "Envelope header, float64[5] position, float64[5] velocity_limit",
    "JointState": "Envelope header, float64[5] position, float64[5] velocity, float64[5] target,"
                  " int64 last_command_seq, uint8 motion",
    "EStop": "Envelope header, bool engage, string reason",
    "Hold": "Envelope header, string reason",
    "FaultAck": "Envelope header, string code, string operator",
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
        raw = s.encode("utf-8") + b"\x00"   # the length counts the terminating NUL (never 0)
        self.prim("uint32", len(raw))
        self.buf += raw


class _Reader:
    def __init__(self, data):
        self.data, self.pos = data, 4

    def align(self, n):
        self.pos += (-(self.pos - 4)) % n

    def take(self, n):
        if self.pos + n > len(self.data):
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

    def count(self, element_size=1):
        """A length or count, rejected early when the rest of the payload cannot hold it."""
        n = self.prim("uint32")
        if n * element_size > len(self.data) - self.pos:
            raise CdrError("count %d larger than the payload" % n)
        return n

    def string(self):
        raw = self.take(self.count())
        if not raw:                         # length 0: accepted as "" (writers never send it)
            return ""
        if raw[-1] != 0 or 0 in raw[:-1]:
            raise CdrError("string without its final NUL, or with a NUL inside")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError("string not UTF-8") from None


def _write_fields(w, msg_type, values):
    for name, typ, count in FIELDS[msg_type]:
        v = values[name]
        if typ in FIELDS:                       # nested message: its fields in place
            _write_fields(w, typ, v)
        elif count is not None:                 # T[N] (no count) or T[] (count first)
            if count == -1:
                w.prim("uint32", len(v))
            elif len(v) != count:
                raise ValueError("%s needs %d elements" % (name, count))
            if typ == "uint8":                  # bytes (images): as they are
                w.buf += bytes(v)
            else:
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
        elif count is not None:   # T[N] or T[]; a string takes at least its 4-byte length
            n = count if count != -1 else r.count(4 if typ == "string" else
                                                  struct.calcsize(PRIMS[typ]))
            out[name] = (bytes(r.take(n)) if typ == "uint8" else
                         [r.string() if typ == "string" else r.prim(typ) for _ in range(n)])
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
    """CDR payload -> fields; raises CdrError on everything section 3 calls malformed."""
    data = bytes(payload)
    if len(data) < 4 or data[:2] != ENCAPSULATION[:2]:  # bytes 2-3 (options) are ignored
        raise CdrError("not little-endian plain CDR (encapsulation %s)" % data[:4].hex())
    r = _Reader(data)
    out = _read_fields(r, msg_type)
    rest = data[r.pos:]
    # Up to 3 zero bytes may pad the end; more is malformed unless the sender's minor version
    # is newer than ours: minors append fields, which we ignore (section 4).
    minor = out["header"]["protocol_minor"] if "header" in out else out.get("protocol_minor", 0)
    if (len(rest) > 3 or any(rest)) and minor <= PROTOCOL_MINOR:
        raise CdrError("%d bytes after the last field" % len(rest))
    return out


def parse_key_version(key):
    """'octscan/v1/<robot>/...' -> 1; None when the segment is not v<digits>."""
    parts = str(key).split("/")
    m = re.fullmatch(r"v([0-9]+)", parts[1]) if len(parts) > 1 else None
    return int(m.group(1)) if m else None


# ---------------------------------------------------------------------------------------------
# The robot. REPLACE THIS CLASS by your motor drivers: step() sends targets to the drives and
# reads back the encoders, stop() is your drives' quick stop.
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
# BridgeCore: input checks (section 4) and robot-side safety (sections 5 and 6), no network.
# Time is passed in (`now`, monotonic seconds), so the selftest can drive it without a clock.
# Not thread-safe: ZenohBridge calls it under one lock.
class BridgeCore:
    TIMEOUT_S = 0.100          # command watchdog and backend heartbeat timeout
    LATCH_S = 0.300            # no command this long while commanded: latch command_timeout
    REJECT_EVENT_S = 1.0       # at most one command_rejected event per second
    COUNTERS = ["commands_accepted", "rejected_malformed", "rejected_version",
                "rejected_nonfinite", "rejected_estop", "rejected_stale",
                "clamped_to_limits", "watchdog_trips"]
    INPUTS = {"cmd/joints": "JointCommand", "cmd/estop": "EStop", "heartbeat/backend": "Heartbeat",
              "cmd/hold": "Hold", "cmd/ack": "FaultAck", "cmd/stop": "EStop"}

    def __init__(self, joints=None):
        self.joints = joints or ToyJoints()
        self.counters = dict.fromkeys(self.COUNTERS, 0)
        self.faults = {}              # active faults: code -> message
        self.events = []              # Fault messages (fields) waiting to be published
        self.estop = False
        self.latched = {}             # latched faults (STATE_FAULT): code -> message
        self.commanded = False        # commands came and no Hold/E-stop said they would stop
        self.armed = False            # a command was accepted since the last hold
        self.motion = MOTION_HOLDING  # a bridge holds from its start (section 6.2)
        self.target = list(self.joints.position)  # the last accepted command's (clamped) target
        self.hold = list(self.joints.position)    # what we track while not following
        self.speed = list(ToyJoints.SPEED)
        self.last_cmd = None          # (seq, stamp_ns) for the staleness check
        self.last_command_seq = -1    # JointState.last_command_seq: -1 before the first
        self.last_cmd_time = None     # `now` of the last accepted command, for the watchdog
        self.last_hb_time = None      # `now` of the last valid backend heartbeat
        self.backend_tokens = 0       # live backend liveliness tokens
        self.backend_alive = False
        self.last_reject_event, self.rejects_since_event = None, 0

    # -- inputs ----------------------------------------------------------------------------------
    def handle(self, stream, key_version, payload, now):
        """One input (stream: a key of INPUTS; key_version: the int of the key's v<N> segment or
        None) through section 4. Returns the counters it incremented. Never raises."""
        before = dict(self.counters)
        try:
            msg = self._check(self.INPUTS[stream], key_version, bytes(payload), now)
            if stream == "cmd/estop":
                self._estop(msg)
            elif stream == "cmd/stop":  # minor 2: a watcher's stop; it never resets
                if msg is not None and not msg["engage"]:
                    self._reject("rejected_malformed", "an E-stop reset on cmd/stop", now)
                else:
                    self._engage(msg["reason"] if msg else "unreadable stop: engaged anyway")
            elif msg is not None and stream == "cmd/joints":
                self._command(msg, now)
            elif msg is not None and stream == "cmd/hold":
                self._hold_requested(msg)
            elif msg is not None and stream == "cmd/ack":
                self._acknowledge(msg)
            elif msg is not None:
                self.last_hb_time = now  # only a heartbeat that passes the checks counts
        except Exception as e:  # a bug must not crash the bridge or move the robot (6.6)
            self._reject("rejected_malformed", "%s handler: %r" % (stream, e), now)
            if stream in ("cmd/estop", "cmd/stop"):
                self._engage("unreadable E-stop: engaged anyway")
        return [k for k in self.COUNTERS if self.counters[k] != before[k]]

    def _check(self, msg_type, key_version, payload, now):
        """Checks 1-3 of section 4: the decoded message, or None once the rejection is counted."""
        if key_version != PROTOCOL_VERSION:
            return self._reject("rejected_version", "%s on a v%s key" % (msg_type, key_version),
                                now)
        try:
            msg = decode(msg_type, payload)
        except CdrError as e:
            return self._reject("rejected_malformed", "malformed %s: %s" % (msg_type, e), now)
        if msg["header"]["protocol_version"] != PROTOCOL_VERSION:
            return self._reject("rejected_version", "%s of protocol_version %d"
                                % (msg_type, msg["header"]["protocol_version"]), now)
        return msg

    def _command(self, cmd, now):
        """Check 4 of section 4, then accept (5)."""
        seq, stamp = cmd["header"]["seq"], cmd["header"]["stamp_ns"]
        if not all(map(math.isfinite, cmd["position"] + cmd["velocity_limit"])):
            return self._reject("rejected_nonfinite", "non-finite value in command %d" % seq, now)
        if any(v < 0 for v in cmd["velocity_limit"]):
            return self._reject("rejected_malformed", "negative velocity_limit in command %d"
                                % seq, now)
        if self.estop:
            return self._reject("rejected_estop", "E-stop engaged: command %d refused" % seq, now)
        if self.latched:
            return self._reject("rejected_estop", "latched %s: command %d refused until a FaultAck"
                                % (",".join(sorted(self.latched)), seq), now)
        # seq 0 with a newer stamp: a restarted backend (section 4), even before its token shows
        restart = seq == 0 and self.last_cmd is not None and stamp > self.last_cmd[1]
        if self.last_cmd and not restart and (seq <= self.last_cmd[0] or stamp < self.last_cmd[1]):
            return self._reject("rejected_stale", "stale command %d (last accepted %d)"
                                % (seq, self.last_cmd[0]), now)
        lo, hi = ToyJoints.LOWER, ToyJoints.UPPER
        target = [min(max(x, lo[i]), hi[i]) for i, x in enumerate(cmd["position"])]
        if target != cmd["position"]:
            self.counters["clamped_to_limits"] += 1  # one per command, not per joint
        # velocity_limit 0 = our own limit; a command may slow a joint, never speed it up
        self.speed = [min(v, s) if v > 0 else s
                      for v, s in zip(cmd["velocity_limit"], ToyJoints.SPEED)]
        self.target, self.armed, self.commanded = target, True, True
        self.last_cmd, self.last_command_seq, self.last_cmd_time = (seq, stamp), seq, now
        self.counters["commands_accepted"] += 1
        self._set_fault("watchdog_hold", False, "a command arrived: following again")

    def _estop(self, msg):
        """Only a readable v1 E-stop (msg) resets; any other engages, whatever it says."""
        if msg is None:
            self._engage("E-stop on another version, or unreadable: engaged anyway")
        elif msg["engage"]:
            self._engage(msg["reason"] or "E-stop")
        elif self.estop:
            self.estop = self.armed = False  # after a reset nothing moves until a new command
            self.hold = list(self.joints.position)
            self._set_fault("estop", False, "E-stop reset: holding until a new command")

    def _hold_requested(self, msg):
        """Hold (minor 1): the backend stops on purpose; no watchdog, no latch, no fault."""
        self.armed = self.commanded = False
        self._set_fault("watchdog_hold", False, "hold requested: %s" % msg["reason"])

    def _acknowledge(self, msg):
        """FaultAck (minor 1): clear one latched fault ("" all); nothing moves until a command."""
        codes = [c for c in list(self.latched) if msg["code"] in ("", c)]
        for code in codes:
            del self.latched[code]
            self._set_fault(code, False, "acknowledged by %s" % (msg["operator"] or "the operator"))
        if codes:
            self.armed = self.commanded = False
            self.hold = list(self.joints.position)

    def _latch(self, code, message):
        """A latched fault: stop like an E-stop, refuse commands until acknowledged."""
        self.joints.stop()
        self.latched[code] = message
        self.armed = self.commanded = False
        self.hold = list(self.joints.position)
        self._set_fault(code, True, message, SEVERITY_ERROR)

    def _engage(self, reason):
        """Stop at once (here, in the handler, not at the next loop tick) and latch."""
        self.joints.stop()  # a real bridge calls its drives' quick stop here
        self.estop, self.armed, self.commanded, self.motion = True, False, False, MOTION_STOPPED
        self.hold = list(self.joints.position)
        self._set_fault("estop", True, reason, SEVERITY_ERROR)

    def on_backend_token(self, present):
        """The backend's liveliness token appeared (present) or vanished."""
        if present:
            self.backend_tokens += 1
            self.last_cmd = None  # a (re)started backend numbers its commands from 0 again
            self._set_fault("backend_lost", False, "backend token appeared")
        else:
            self.backend_tokens = max(0, self.backend_tokens - 1)

    # -- faults and rejections -------------------------------------------------------------------
    def _set_fault(self, code, active, message, severity=SEVERITY_WARNING):
        """Raise or clear a fault, only on change; a clear is an info event."""
        if active == (code in self.faults):
            return
        if active:
            self.faults[code] = message
        else:
            del self.faults[code]
            severity = SEVERITY_INFO
        self.events.append({"code": code, "severity": severity, "active": active,
                            "message": message})

    def _reject(self, counter, why, now):
        """Count a rejected input (never act on it); a command_rejected event at most 1/s."""
        self.counters[counter] += 1
        last = self.last_reject_event
        if last is not None and now - last < self.REJECT_EVENT_S:
            self.rejects_since_event += 1
            return None
        more = " (+%d more since the last event)" % self.rejects_since_event
        self.events.append({"code": "command_rejected", "severity": SEVERITY_WARNING,
                            "active": False, "message": "%s: %s%s" % (counter, why, more)})
        self.last_reject_event, self.rejects_since_event = now, 0
        return None

    # -- the position loop -------------------------------------------------------------------
    def tick(self, now, dt):
        """Backend presence, watchdog, then one step of the joints. Returns JointState fields."""
        following = self.motion == MOTION_FOLLOWING
        alive = (self.backend_tokens > 0 and self.last_hb_time is not None
                 and now - self.last_hb_time <= self.TIMEOUT_S)
        if alive != self.backend_alive:
            self.backend_alive = alive
            if alive:
                self._set_fault("backend_lost", False, "backend back (token and heartbeat)")
            else:                 # hold; motion resumes with the next accepted command
                self.armed = False
                if following:
                    self._set_fault("backend_lost", True, "backend token gone or no heartbeat"
                                    " for 100 ms: holding")
        elif following and now - self.last_cmd_time > self.TIMEOUT_S:   # section 6.3
            self.armed = False
            self.counters["watchdog_trips"] += 1
            self._set_fault("watchdog_hold", True, "no valid command for 100 ms: holding")
        if self.commanded and not self.estop and now - self.last_cmd_time > self.LATCH_S:
            self._latch("command_timeout", "no command for 300 ms while commanded: latched,"
                        " acknowledge (FaultAck) before moving")
        # Following needs a live backend: a bridge that has never seen one simply holds (6.4).
        motion = (MOTION_STOPPED if self.estop or self.latched else
                  MOTION_FOLLOWING if self.armed and alive else MOTION_HOLDING)
        if motion != MOTION_FOLLOWING and self.motion == MOTION_FOLLOWING:
            self.hold = list(self.joints.position)  # hold where we are now, not at the target
        self.motion = motion
        tracked = self.target if motion == MOTION_FOLLOWING else self.hold
        self.joints.step(tracked, self.speed if motion == MOTION_FOLLOWING else ToyJoints.SPEED,
                         dt)
        return {"position": list(self.joints.position), "velocity": list(self.joints.velocity),
                "target": list(tracked), "last_command_seq": self.last_command_seq,
                "motion": motion}

    def state(self):
        # STATE_FAULT: latched faults (command_timeout; add your drive errors, limit switches)
        if self.estop:
            return STATE_ESTOP
        if self.latched:
            return STATE_FAULT
        return STATE_OK if self.motion == MOTION_FOLLOWING else STATE_HOLDING

    def status_key(self):
        """What makes a status go out at once when it changes (not the counters)."""
        return self.state(), self.backend_alive, tuple(sorted(self.faults))


# ---------------------------------------------------------------------------------------------
# --selftest: the codec against every vectors/*.json, the behaviour against commands.json.
def _from_json(msg_type, fields):
    """Vector fields -> encode()'s input: uint8[] travels as hex in the vectors."""
    out = dict(fields)
    for name, typ, count in FIELDS[msg_type]:
        if typ in FIELDS:
            out[name] = _from_json(typ, fields[name])
        elif typ == "uint8" and count == -1:
            out[name] = bytes.fromhex(fields[name])
    return out


def selftest_codec(vectors_dir):
    """Every valid vector decodes to its fields and re-encodes to its bytes; every invalid one
    is rejected. Returns (vectors, failures)."""
    checked = failures = 0
    for path in sorted(glob.glob(os.path.join(vectors_dir, "*.json"))):
        with open(path) as f:
            doc = json.load(f)
        for v in doc.get("vectors", []):    # (commands.json has "cases" instead)
            msg_type = v.get("message", doc.get("message")).split("/")[-1]
            payload, checked = bytes.fromhex(v["cdr_hex"]), checked + 1
            label = "%s %s" % (os.path.basename(path), v.get("why", msg_type))
            try:
                got = decode(msg_type, payload)
                want = _from_json(msg_type, v["fields"]) if "fields" in v else None
                again = encode(msg_type, want) if want else b""
            except (CdrError, ValueError, struct.error) as e:
                got, want, again = e, None, b""
            if "fields" not in v:            # invalid.json: must be rejected
                ok, what = isinstance(got, CdrError), "rejected (%s)" % got
            else:
                ok, what = got == want and again == payload, "decodes and re-encodes"
            failures += not ok
            print("%s %s: %s" % ("ok  " if ok else "FAIL", label, what if ok else
                                 "decoded %r, re-encoded %s" % (got, again.hex())))
    return checked, failures


def selftest_commands(path):
    """Replay every case of commands.json into a fresh BridgeCore and check each step's expect:
    the counters it incremented, or the E-stop state after it. Returns (cases, steps, failures)."""
    with open(path) as f:
        cases = json.load(f)["cases"]
    steps = failures = 0
    for case in cases:
        core = BridgeCore()
        for i, step in enumerate(case["steps"]):
            key_version, expect = parse_key_version(step["key"]), step["expect"]
            got = core.handle(step["key"].split("/", 3)[3], key_version,
                              bytes.fromhex(step["cdr_hex"]), now=0.001 * i)
            if expect in ("estop", "reset"):
                ok = core.estop == (core.state() == STATE_ESTOP) == (expect == "estop")
                got = "estop" if core.estop else "reset"
            else:                            # a clamped command is also an accepted one
                ok = set(got) == {expect} | ({"commands_accepted"}
                                             if expect == "clamped_to_limits" else set())
            ok = ok and key_version == step["key_version"]
            steps, failures = steps + 1, failures + (not ok)
            print("%s commands.json %s, step %d: expected %s, got %s"
                  % ("ok  " if ok else "FAIL", case["name"], i + 1, expect, got))
    return len(cases), steps, failures


def selftest(vectors_dir):
    """Returns the number of failures (1 if nothing was checked)."""
    checked, failures = selftest_codec(vectors_dir)
    cases, steps, cfail = selftest_commands(os.path.join(vectors_dir, "commands.json"))
    print("codec: %d vectors, %d failures; behaviour: %d cases, %d steps, %d failures"
          % (checked, failures, cases, steps, cfail))
    return failures + cfail if checked and steps else 1


# ---------------------------------------------------------------------------------------------
# ZenohBridge: the session, the streams and the loop around a BridgeCore.
class ZenohBridge:
    LOOP_HZ = 200.0           # position loop and JointState rate (protocol: >= 100 Hz)
    HEARTBEAT_HZ = 50.0
    STATUS_HZ = 10.0

    def __init__(self, robot, endpoint, zenoh_config=None):
        import zenoh  # imported here so that --selftest and `import bridge` need no zenoh
        self.zenoh, self.robot = zenoh, robot
        self.core = BridgeCore()
        self.lock = threading.Lock()  # zenoh calls the handlers on its own threads
        self.seq = {}                 # per-key sequence numbers of what we publish
        self.start_ns = time.monotonic_ns()
        self.loop_hz = 0.0

        if zenoh_config:  # e.g. configs/zenoh/bridge-client.json5, to go through a router
            conf = zenoh.Config.from_file(zenoh_config)
        else:             # PROTOCOL.md section 1: peer, listening, no multicast or gossip
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
            conf.insert_json5("scouting", '{multicast: {enabled: false}, gossip: {enabled: false}}')
        self.session = zenoh.open(conf)
        P, CC = zenoh.Priority, zenoh.CongestionControl
        # QoS of keys.json: (priority, congestion control, express)
        qos = {"state/joints": (P.INTERACTIVE_HIGH, CC.DROP, False),
               "heartbeat/bridge": (P.REAL_TIME, CC.DROP, True),
               "status": (P.INTERACTIVE_HIGH, CC.DROP, False),
               "fault": (P.INTERACTIVE_HIGH, CC.BLOCK, False)}
        self.pubs = {s: self.session.declare_publisher(
            self.key(s), priority=p, congestion_control=c, express=x,
            reliability=zenoh.Reliability.RELIABLE) for s, (p, c, x) in qos.items()}
        # Inputs on every version (`*`): another version's command or heartbeat is counted as
        # rejected_version, and another version's E-stop still stops the robot (section 1).
        self.subs = [self.session.declare_subscriber("octscan/*/%s/%s" % (robot, stream),
                                                     self._on_input(stream))
                     for stream in BridgeCore.INPUTS]
        # with history: a backend whose token was declared before we started is seen
        self.subs.append(self.session.liveliness().declare_subscriber(
            self.key("alive/backend"), self._on_backend_token, history=True))
        self.token = self.session.liveliness().declare_token(self.key("alive/bridge"))

    def key(self, suffix):
        return "octscan/v%d/%s/%s" % (PROTOCOL_VERSION, self.robot, suffix)

    def _on_input(self, stream):
        def handler(sample):
            key_version, payload = parse_key_version(sample.key_expr), sample.payload.to_bytes()
            with self.lock:
                self.core.handle(stream, key_version, payload, time.monotonic())
        return handler

    def _on_backend_token(self, sample):
        with self.lock:
            self.core.on_backend_token(sample.kind == self.zenoh.SampleKind.PUT)

    def publish(self, suffix, msg_type, fields):
        """Called from the loop thread only."""
        seq = self.seq.get(suffix, 0)  # per key, from 0
        self.seq[suffix] = seq + 1
        fields["header"] = {"protocol_version": PROTOCOL_VERSION, "protocol_minor": PROTOCOL_MINOR,
                            "seq": seq, "stamp_ns": time.time_ns()}
        self.pubs[suffix].put(encode(msg_type, fields))

    def status_fields(self):
        c = self.core
        return dict(c.counters, bridge_name=self.robot, time_mode="realtime", state=c.state(),
                    backend_alive=c.backend_alive,
                    sim_time_ns=time.monotonic_ns() - self.start_ns,  # our clock since start
                    joint_loop_hz=self.loop_hz, camera_hz=0.0, oct_hz=0.0,
                    active_faults=sorted(c.faults))

    def run(self, duration=None):
        period = 1.0 / self.LOOP_HZ
        hb_every = round(self.LOOP_HZ / self.HEARTBEAT_HZ)
        status_every = round(self.LOOP_HZ / self.STATUS_HZ)
        start = last = next_tick = time.monotonic()
        tick, window_start, window_ticks, sent_key = 0, start, 0, None
        while duration is None or last - start < duration:
            now = time.monotonic()
            dt, last = min(now - last, 4 * period), now  # a late tick must not jump the joints
            with self.lock:
                state = self.core.tick(now, dt)
                faults, self.core.events = self.core.events, []
                status = None
                key = self.core.status_key()  # at 10 Hz, and at once on a change
                if key != sent_key or tick % status_every == 0:
                    status, sent_key = self.status_fields(), key
            # publish outside the lock: a blocking put must not stall the input handlers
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
    ap.add_argument("--selftest", action="store_true",
                    help="check the codec and the input handling against the vectors")
    ap.add_argument("--vectors", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                      "..", "..", "shared", "vectors"))
    args = ap.parse_args()
    if args.selftest:
        sys.exit(1 if selftest(args.vectors) else 0)
    if not re.fullmatch(r"[a-z][a-z0-9_]*", args.robot):
        ap.error("--robot: lower-case letters, digits and _, starting with a letter (section 1)")
    bridge = ZenohBridge(args.robot, args.endpoint, args.zenoh_config)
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
