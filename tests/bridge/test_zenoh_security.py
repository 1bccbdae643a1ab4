"""Multi-host security: the router of configs/zenoh/secure/ (TLS, mTLS, deny by default).

Certificates come from scripts/zenoh_certs.sh into a temporary directory, plus a rogue certificate
(CN ``octscan-rogue``) signed by the same CA and a second CA's set (its ``octscan-service`` is an
impostor). The shipped configurations are copied with only the certificate directory and the port
changed; a router (zenoh-python in router mode, in this process) and client sessions of the
service, the bridge and the rogue meet on a free loopback port, scouting off.

A refusal proves something only if the same path works at the same time: each negative test first
waits for a legitimate message on the same key to arrive, then keeps the forbidden one coming for
at least a second, then checks that the path still works. Two control tests show that these checks
catch a leak: with ``default_permission: "allow"`` the rogue's commands arrive, and a rogue that is
told about the bridge's subscriber (so its own zenoh does send) is still stopped by the router.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from octscan.bridge import keys
from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import SessionSettings
from octscan.config import load_config
from octscan.processes import free_loopback_port
from octscan.twin.bridge_sim import BridgeSim

ROOT = Path(__file__).resolve().parents[2]
SECURE = ROOT / "configs" / "zenoh" / "secure"
CERT_SCRIPT = ROOT / "scripts" / "zenoh_certs.sh"
SHIPPED_CERTS = "configs/zenoh/secure/certs/"
ROBOT = "twin"
SETTLE_S = 1.0
"""How long a forbidden message keeps being sent after the legitimate one arrived."""
ARRIVAL_S = 5.0
REFUSED_CONNECT_MS = 1000

pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None or shutil.which("bash") is None,
    reason="needs openssl and bash to make certificates",
)


def k(suffix: str) -> str:
    return keys.key(ROBOT, suffix)


SERVICE_PUTS = [s.suffix for s in keys.STREAMS if s.direction != "bridge->backend"
                and s.suffix != keys.SIM_STEP]  # fmt: skip
BRIDGE_PUTS = [s.suffix for s in keys.STREAMS if s.direction == "bridge->backend"]


# -- certificates ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pki:
    certs: Path
    """scripts/zenoh_certs.sh's output, plus rogue.pem / rogue-key.pem from the same CA."""
    other: Path
    """scripts/zenoh_certs.sh's output in another directory: another CA, the same names."""


def _make_rogue(certs: Path) -> None:
    """A client certificate signed by the octscan CA, but with the common name octscan-rogue."""
    key, crt, csr, ext = (certs / n for n in ("rogue-key.pem", "rogue.pem", "rogue.csr", "r.ext"))
    ext.write_text("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                   "extendedKeyUsage=clientAuth\n")  # fmt: skip
    run = [
        ["openssl", "genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256",
         "-out", str(key)],
        ["openssl", "req", "-new", "-key", str(key), "-subj", "/O=octscan/CN=octscan-rogue",
         "-out", str(csr)],
        ["openssl", "x509", "-req", "-in", str(csr), "-CA", str(certs / "ca.pem"),
         "-CAkey", str(certs / "ca-key.pem"), "-set_serial", "4242", "-days", "2",
         "-extfile", str(ext), "-out", str(crt)],
    ]  # fmt: skip
    for cmd in run:
        subprocess.run(cmd, check=True, capture_output=True)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    base = tmp_path_factory.mktemp("zenoh-pki")
    certs, other = base / "certs", base / "other-ca"
    made = subprocess.run(["bash", str(CERT_SCRIPT), str(certs)], check=True,
                          capture_output=True, text=True)  # fmt: skip
    assert "8 file(s) made" in made.stdout, made.stdout
    again = subprocess.run(["bash", str(CERT_SCRIPT), str(certs)], check=True,
                           capture_output=True, text=True)  # fmt: skip
    assert "0 file(s) made" in again.stdout, again.stdout  # idempotent
    for name in ("ca", "router", "service", "bridge"):
        assert (certs / f"{name}-key.pem").stat().st_mode & 0o777 == 0o600
    _make_rogue(certs)
    subprocess.run(["bash", str(CERT_SCRIPT), str(other)], check=True, capture_output=True)
    return Pki(certs, other)


# -- configuration copies ------------------------------------------------------------------------
def _copy(name: str, dst: Path, certs: Path, port: int, *swaps: tuple[str, str]) -> Path:
    """configs/zenoh/secure/<name> with the certificate directory and the port replaced."""
    text = (SECURE / name).read_text()
    address = "tls/0.0.0.0:7447" if name == "router.json5" else "tls/127.0.0.1:7447"
    for old, new in (
        (SHIPPED_CERTS, f"{certs}/"),
        (address, f"tls/127.0.0.1:{port}"),
        *swaps,
    ):
        assert old in text, f"{name} no longer contains {old!r}: update this test"
        text = text.replace(old, new)
    dst.write_text(text)
    return dst


@dataclass(frozen=True)
class Files:
    router: Path
    service: Path
    bridge: Path
    rogue: Path
    port: int


def _files(pki: Pki, directory: Path) -> Files:
    directory.mkdir(parents=True, exist_ok=True)
    port = free_loopback_port()
    c = pki.certs
    return Files(
        router=_copy("router.json5", directory / "router.json5", c, port),
        service=_copy("service-client.json5", directory / "service.json5", c, port),
        bridge=_copy("bridge-client.json5", directory / "bridge.json5", c, port),
        rogue=_copy("service-client.json5", directory / "rogue.json5", c, port,
                    ("service.pem", "rogue.pem"), ("service-key.pem", "rogue-key.pem")),
        port=port,
    )  # fmt: skip


def _config(path: Path, **json_values: Any) -> zenoh.Config:
    """A copied file, with some keys set (``connect__timeout_ms=...`` for connect/timeout_ms)."""
    conf = zenoh.Config.from_file(str(path))
    for key, value in json_values.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    return conf


def _refusable(path: Path, **json_values: Any) -> zenoh.Config:
    """A client that gives up after a second instead of retrying forever (timeout_ms -1)."""
    return _config(path, connect__timeout_ms=REFUSED_CONNECT_MS, connect__exit_on_failure=True,
                   **json_values)  # fmt: skip


# -- a network of router and clients ------------------------------------------------------------
@dataclass
class Net:
    files: Files
    router: zenoh.Session
    service: zenoh.Session
    bridge: zenoh.Session
    rogue: zenoh.Session
    extra: list[zenoh.Session] = field(default_factory=list)

    def client(self, path: Path) -> zenoh.Session:
        """Another client session, closed with the network."""
        session = zenoh.open(_config(path))
        self.extra.append(session)
        return session

    def close(self) -> None:
        for s in [*self.extra, self.rogue, self.bridge, self.service, self.router]:
            s.close()


def open_net(files: Files, edit_acl: Callable[[dict[str, Any]], None] | None = None) -> Net:
    router_conf = _config(files.router)
    if edit_acl is not None:
        acl = json.loads(router_conf.get_json("access_control"))
        edit_acl(acl)
        router_conf.insert_json5("access_control", json.dumps(acl))
    router = zenoh.open(router_conf)
    opened = [router]
    try:
        for path in (files.service, files.bridge, files.rogue):
            opened.append(zenoh.open(_config(path)))
    except Exception:
        for s in opened:
            s.close()
        raise
    _, service, bridge, rogue = opened
    for s in (service, bridge, rogue):
        assert list(s.info.routers_zid()), "a client with a valid certificate did not connect"
    return Net(files, router, service, bridge, rogue)


@pytest.fixture(scope="module")
def files(pki: Pki, tmp_path_factory: pytest.TempPathFactory) -> Files:
    return _files(pki, tmp_path_factory.mktemp("zenoh-configs"))


@pytest.fixture(scope="module")
def net(files: Files) -> Iterator[Net]:
    network = open_net(files)
    try:
        yield network
    finally:
        network.close()


# -- observing ------------------------------------------------------------------------------------
class Inbox:
    """Every payload a subscriber of one session got."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._lock = threading.Lock()
        self._payloads: list[bytes] = []
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._payloads.append(sample.payload.to_bytes())

    def payloads(self) -> set[bytes]:
        with self._lock:
            return set(self._payloads)

    def close(self) -> None:
        self._sub.undeclare()


def _until(done: Callable[[], bool], timeout_s: float, each: Callable[[], object]) -> bool:
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() >= deadline:
            return False
        each()
        time.sleep(0.05)
    return True


def exchange(
    inbox: Inbox,
    legit: Callable[[bytes], None],
    forbidden: list[Callable[[], None]],
) -> set[bytes]:
    """Send the forbidden messages while a legitimate one arrives, then SETTLE_S more, then
    check that the path still works; what the inbox got."""

    def send_forbidden() -> None:
        for send in forbidden:
            send()

    def send_both(payload: bytes) -> Callable[[], None]:
        def send() -> None:
            legit(payload)
            send_forbidden()

        return send

    assert _until(
        lambda: b"legit-first" in inbox.payloads(), ARRIVAL_S, send_both(b"legit-first")
    ), "the legitimate message never arrived: the setup is broken, a refusal would prove nothing"
    end = time.monotonic() + SETTLE_S
    _until(lambda: time.monotonic() >= end, SETTLE_S + 1.0, send_forbidden)
    assert _until(lambda: b"legit-last" in inbox.payloads(), ARRIVAL_S, send_both(b"legit-last")), (
        "the legitimate path stopped working during the test"
    )
    return inbox.payloads()


def _matches(publisher: zenoh.Publisher | zenoh.Querier) -> bool:
    """Whether the router told this client of a subscriber (queryable) for it."""
    status = publisher.matching_status  # a MatchingStatus (zenoh's stubs say bool)
    return bool(getattr(status, "matching", status))


def putter(session: zenoh.Session, suffix: str, payload: bytes) -> Callable[[], None]:
    publisher = session.declare_publisher(k(suffix))
    return lambda: publisher.put(payload)


def legit_putter(session: zenoh.Session, suffix: str) -> Callable[[bytes], None]:
    publisher = session.declare_publisher(k(suffix))
    return lambda payload: publisher.put(payload)


# -- the configurations ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(p.name for p in SECURE.glob("*.json5")))
def test_each_secure_config_uses_tls_only_without_scouting(name: str) -> None:
    conf = zenoh.Config.from_file(str(SECURE / name))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True
    assert tls["root_ca_certificate"] == SHIPPED_CERTS + "ca.pem"


def test_the_router_denies_by_default() -> None:
    acl = json.loads(
        zenoh.Config.from_file(str(SECURE / "router.json5")).get_json("access_control")
    )
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(rule["permission"] == "allow" for rule in acl["rules"])
    names = sorted(n for s in acl["subjects"] for n in s["cert_common_names"])
    assert names == ["octscan-bridge", "octscan-service"]


# -- what the service and the bridge may do -------------------------------------------------------
@pytest.mark.parametrize("suffix", SERVICE_PUTS)
def test_each_service_stream_reaches_the_bridge(net: Net, suffix: str) -> None:
    # The bridge listens on every version, as BridgeSim does (octscan/*/<robot>/...).
    inbox = Inbox(net.bridge, keys.any_version_key(ROBOT, suffix))
    send = legit_putter(net.service, suffix)
    try:
        assert _until(lambda: b"go" in inbox.payloads(), ARRIVAL_S, lambda: send(b"go"))
    finally:
        inbox.close()


@pytest.mark.parametrize("suffix", BRIDGE_PUTS)
def test_each_bridge_stream_reaches_the_service(net: Net, suffix: str) -> None:
    inbox = Inbox(net.service, k(suffix))
    send = legit_putter(net.bridge, suffix)
    try:
        assert _until(lambda: b"go" in inbox.payloads(), ARRIVAL_S, lambda: send(b"go"))
    finally:
        inbox.close()


# -- the rogue: a certificate of the right CA with another name -----------------------------------
def test_a_rogue_with_a_ca_signed_certificate_cannot_command_the_bridge(net: Net) -> None:
    inbox = Inbox(net.bridge, keys.any_version_key(ROBOT, "cmd/**"))
    estop = net.rogue.declare_publisher(k(keys.CMD_ESTOP))
    try:
        got = exchange(
            inbox,
            legit_putter(net.service, keys.CMD_JOINTS),
            [
                putter(net.rogue, keys.CMD_JOINTS, b"rogue-joints"),
                lambda: estop.put(b"rogue-estop"),
                lambda: net.rogue.put(k(keys.CMD_ESTOP), b"rogue-estop-put"),
            ],
        )
    finally:
        inbox.close()
    assert got == {b"legit-first", b"legit-last"}


def test_a_rogue_cannot_publish_state_to_the_service(net: Net) -> None:
    inbox = Inbox(net.service, k(keys.STATE_JOINTS))
    try:
        got = exchange(
            inbox,
            legit_putter(net.bridge, keys.STATE_JOINTS),
            [putter(net.rogue, keys.STATE_JOINTS, b"rogue-state")],
        )
    finally:
        inbox.close()
    assert got == {b"legit-first", b"legit-last"}


def test_a_rogue_cannot_eavesdrop_on_commands_or_state(net: Net) -> None:
    taps = [Inbox(net.rogue, "octscan/**"), Inbox(net.rogue, k(keys.CMD_JOINTS)),
            Inbox(net.rogue, k(keys.STATE_JOINTS))]  # fmt: skip
    to_bridge = Inbox(net.bridge, k(keys.CMD_JOINTS))
    to_service = Inbox(net.service, k(keys.STATE_JOINTS))
    state = legit_putter(net.bridge, keys.STATE_JOINTS)
    try:
        exchange(to_bridge, legit_putter(net.service, keys.CMD_JOINTS), [lambda: state(b"s")])
        assert _until(lambda: b"s" in to_service.payloads(), ARRIVAL_S, lambda: state(b"s"))
        assert [tap.payloads() for tap in taps] == [set(), set(), set()]
    finally:
        for inbox in (*taps, to_bridge, to_service):
            inbox.close()


def test_a_rogue_cannot_pose_as_the_bridge(net: Net) -> None:
    seen: list[zenoh.SampleKind] = []
    watch = net.service.liveliness().declare_subscriber(
        k(keys.LIVELINESS_BRIDGE), lambda s: seen.append(s.kind), history=True
    )
    fake_token = net.rogue.liveliness().declare_token(k(keys.LIVELINESS_BRIDGE))
    fake_step = net.rogue.declare_queryable(
        k(keys.SIM_STEP), lambda q: q.reply(q.key_expr, b"rogue")
    )
    token = step = None
    try:
        # The rogue's token and sim/step queryable are up for a second, and the service sees
        # neither ...
        t = time.monotonic()
        replies = list(net.service.get(k(keys.SIM_STEP), timeout=SETTLE_S))
        time.sleep(max(0.0, SETTLE_S - (time.monotonic() - t)))
        assert [r.ok for r in replies if r.ok is not None] == []
        assert seen == []
        # ... while it does see the bridge's, on the same keys.
        token = net.bridge.liveliness().declare_token(k(keys.LIVELINESS_BRIDGE))
        step = net.bridge.declare_queryable(k(keys.SIM_STEP), lambda q: q.reply(q.key_expr, b"ok"))
        assert _until(lambda: seen == [zenoh.SampleKind.PUT], ARRIVAL_S, lambda: None)
        answers: list[list[bytes]] = []

        def step_answered() -> bool:
            replies = net.service.get(k(keys.SIM_STEP), timeout=ARRIVAL_S)
            answers.append([r.ok.payload.to_bytes() for r in replies if r.ok is not None])
            return bool(answers[-1])

        # (the queryable may reach the router a moment after the token)
        assert _until(step_answered, ARRIVAL_S, lambda: None)
        assert answers[-1] == [b"ok"]
    finally:
        for entity in (step, token, fake_step, fake_token, watch):
            if entity is not None:
                entity.undeclare()


def test_the_service_querier_sees_the_bridge_stepper(net: Net) -> None:
    # A zenoh Querier sends only where the router told it of a queryable (rule
    # service-sees-stepper); Session.get asks the router in any case.
    step = net.bridge.declare_queryable(k(keys.SIM_STEP), lambda q: q.reply(q.key_expr, b"ok"))
    querier = net.service.declare_querier(k(keys.SIM_STEP), timeout=ARRIVAL_S)
    try:
        assert _until(lambda: _matches(querier), ARRIVAL_S, lambda: None)
        assert [r.ok.payload.to_bytes() for r in querier.get() if r.ok is not None] == [b"ok"]
    finally:
        querier.undeclare()
        step.undeclare()


def test_a_rogue_cannot_step_the_twin_or_see_the_service(net: Net) -> None:
    asked: list[bytes] = []

    def on_step(query: zenoh.Query) -> None:
        asked.append(b"" if query.payload is None else query.payload.to_bytes())
        query.reply(query.key_expr, b"ok")

    step = net.bridge.declare_queryable(k(keys.SIM_STEP), on_step)
    token = net.service.liveliness().declare_token(k(keys.LIVELINESS_BACKEND))
    try:
        # The service's step is answered: the bridge's queryable is known to the router.
        def service_step() -> bool:
            replies = net.service.get(k(keys.SIM_STEP), payload=b"service", timeout=2.0)
            return any(r.ok is not None for r in replies)

        assert _until(service_step, ARRIVAL_S, lambda: None)
        t = time.monotonic()
        replies = list(net.rogue.get(k(keys.SIM_STEP), payload=b"rogue", timeout=SETTLE_S))
        alive = list(net.rogue.liveliness().get(k("alive/**"), timeout=0.3))
        time.sleep(max(0.0, SETTLE_S - (time.monotonic() - t)))
        assert replies == [] and alive == []
        assert b"rogue" not in asked and b"service" in asked
    finally:
        token.undeclare()
        step.undeclare()


# -- the two legitimate clients outside their roles -----------------------------------------------
def test_the_bridge_cannot_send_commands_even_to_another_bridge(net: Net) -> None:
    # A second bridge (another robot's, same certificate name) would take the commands ...
    other_bridge = net.client(net.files.bridge)
    inbox = Inbox(other_bridge, keys.any_version_key(ROBOT, "cmd/**"))
    try:
        got = exchange(
            inbox,
            legit_putter(net.service, keys.CMD_JOINTS),
            [
                putter(net.bridge, keys.CMD_JOINTS, b"bridge-joints"),
                putter(net.bridge, keys.CMD_ESTOP, b"bridge-estop"),
                putter(net.bridge, keys.HEARTBEAT_BACKEND, b"bridge-heartbeat"),
            ],
        )
    finally:
        inbox.close()
    # ... but only the service's arrive.
    assert got == {b"legit-first", b"legit-last"}


def test_the_service_cannot_forge_the_bridge_state(net: Net) -> None:
    other_service = net.client(net.files.service)  # e.g. a recorder with the service's certificate
    inbox = Inbox(other_service, k(keys.STATE_JOINTS))
    try:
        got = exchange(
            inbox,
            legit_putter(net.bridge, keys.STATE_JOINTS),
            [putter(net.service, keys.STATE_JOINTS, b"service-state")],
        )
    finally:
        inbox.close()
    assert got == {b"legit-first", b"legit-last"}


# -- clients the TLS layer turns away -------------------------------------------------------------
def test_a_client_without_a_certificate_cannot_connect(files: Files) -> None:
    zenoh.open(_refusable(files.service)).close()  # control: the same client with its certificate
    no_cert = _refusable(files.service, transport__link__tls__enable_mtls=False,
                         transport__link__tls__connect_certificate=None,
                         transport__link__tls__connect_private_key=None)  # fmt: skip
    # zenoh.open of a client raises once connect/timeout_ms passed without a router (with the
    # shipped timeout_ms: -1 it would keep trying, and block, forever).
    t = time.monotonic()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(no_cert)
    assert time.monotonic() - t < REFUSED_CONNECT_MS / 1000 + 3.0


def test_a_certificate_of_another_ca_cannot_connect_even_with_the_service_name(
    files: Files, pki: Pki
) -> None:
    impostor = _refusable(
        files.service,
        transport__link__tls__connect_certificate=str(pki.other / "service.pem"),
        transport__link__tls__connect_private_key=str(pki.other / "service-key.pem"),
    )
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(impostor)


def test_the_service_refuses_a_router_of_another_ca(files: Files, pki: Pki) -> None:
    port = free_loopback_port()
    fake = zenoh.open(_config(
        files.router,
        listen__endpoints=[f"tls/127.0.0.1:{port}"],
        transport__link__tls__root_ca_certificate=str(pki.other / "ca.pem"),
        transport__link__tls__listen_certificate=str(pki.other / "router.pem"),
        transport__link__tls__listen_private_key=str(pki.other / "router-key.pem"),
    ))  # fmt: skip
    try:
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(_refusable(files.service, connect__endpoints=[f"tls/127.0.0.1:{port}"]))
    finally:
        fake.close()


# -- controls: the checks above do catch a leak ---------------------------------------------------
def test_with_default_allow_the_same_rogue_commands_reach_the_bridge(
    pki: Pki, tmp_path: Path
) -> None:
    def allow(acl: dict[str, Any]) -> None:
        acl["default_permission"] = "allow"

    network = open_net(_files(pki, tmp_path), allow)
    inbox = Inbox(network.bridge, keys.any_version_key(ROBOT, "cmd/**"))
    rogue = putter(network.rogue, keys.CMD_JOINTS, b"rogue-joints")
    try:
        assert _until(lambda: b"rogue-joints" in inbox.payloads(), ARRIVAL_S, rogue)
    finally:
        inbox.close()
        network.close()


def test_the_router_drops_a_rogue_put_even_when_the_rogue_sees_the_subscriber(
    pki: Pki, tmp_path: Path
) -> None:
    # A client sends a put only where the router told it of a subscriber; the rogue of the
    # shipped file is told of none. Here it gets every right of the service but sending puts, so
    # its zenoh does send them: the router's ingress rule alone must stop them.
    def rogue_without_puts(acl: dict[str, Any]) -> None:
        service = next(p for p in acl["policies"] if p["subjects"] == ["service"])
        acl["subjects"].append({"id": "rogue", "cert_common_names": ["octscan-rogue"]})
        rules = [r for r in service["rules"] if r != "service-sends"]
        assert len(rules) == len(service["rules"]) - 1
        acl["policies"].append({"id": "rogue-policy", "subjects": ["rogue"], "rules": rules})

    network = open_net(_files(pki, tmp_path), rogue_without_puts)
    inbox = Inbox(network.bridge, keys.any_version_key(ROBOT, "cmd/**"))
    rogue = network.rogue.declare_publisher(k(keys.CMD_JOINTS))
    try:
        assert _until(lambda: _matches(rogue), ARRIVAL_S, lambda: None), (
            "the rogue should see the bridge's subscriber in this variant"
        )
        got = exchange(
            inbox,
            legit_putter(network.service, keys.CMD_JOINTS),
            [lambda: rogue.put(b"rogue-joints")],
        )
    finally:
        inbox.close()
        network.close()
    assert got == {b"legit-first", b"legit-last"}


# -- octscan's own classes through the router -----------------------------------------------------
def test_octscan_client_and_twin_run_lockstep_through_the_secure_router(net: Net) -> None:
    config = load_config(None, [f"bridge.zenoh_config={json.dumps(str(net.files.bridge))}",
                                "twin.time_mode=lockstep"])  # fmt: skip
    bridge = BridgeSim(config)
    bridge.start()
    client = BridgeClient(SessionSettings(config_file=str(net.files.service)), robot=ROBOT)
    try:
        client.wait_for_bridge(10.0)
        # The twin's image publishers know of the client's subscribers (through the router)
        # before the first step: a lock-step frame or B-scan published before that is lost for
        # good, and the step's wait for it failed ("seq 0 announced by sim/step never arrived",
        # twice in some 45 runs, both on loaded machines).
        for publisher in (bridge.pub_bscan, bridge.pub_frame):
            matched = publisher._publisher.matching_status
            assert _until(lambda p=publisher: p._publisher.matching_status.matching, ARRIVAL_S,
                          lambda: None), matched  # fmt: skip
        state = client.joints.latest()
        assert state is not None
        x0 = np.asarray(state.position)
        seq = client.send_joint_command(x0 + np.array([0.0, 0.0, 1.0, 0.0, 0.0]))
        reply = client.sim_step(0.02, after_command_seq=seq)
        assert reply.ok
        state = client.joints.latest()
        assert state is not None and state.position[2] == pytest.approx(x0[2] + 1.0)
        # The bridge sees the service: its liveliness token and heartbeat passed the router.
        assert _until(
            lambda: (s := client.status.latest()) is not None and s.backend_alive,
            ARRIVAL_S, lambda: client.sim_step(0.02),
        )  # fmt: skip
    finally:
        client.close()
        bridge.stop()
