"""The bus's certificates and roles on one host (octscan.bridge.pki, octscan.bridge.acl).

``tls/`` endpoints (the default) mean mutual TLS with this host's certificates, made once on
first use; each process's session then drops, deny by default, what its peers' roles may not
send. Here: two sessions in the test's own process, one per role, on a free loopback port.
"""

from __future__ import annotations

import datetime
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import zenoh
from cryptography import x509

from octscan.bridge import keys
from octscan.bridge.acl import RIGHTS, access_control
from octscan.bridge.pki import ROLES, TlsFiles, ensure_user_pki, make_run_pki
from octscan.bridge.transport import SessionSettings, open_session, tls_files
from octscan.config import load_config
from octscan.errors import ConfigError
from octscan.processes import free_loopback_port


def test_the_default_bus_is_tls_with_this_hosts_certificates_made_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    config = load_config()
    assert config.bridge.endpoint.startswith("tls/")
    assert config.controller.endpoint.startswith("tls/")
    files = tls_files(config, "bridge")
    assert files is not None and files.certificate == tmp_path / "octscan/tls/bridge.pem"
    assert (tmp_path / "octscan/tls").stat().st_mode & 0o777 == 0o700
    assert files.key.stat().st_mode & 0o777 == 0o600
    assert not (tmp_path / "octscan/tls/ca-key.pem").exists()
    made = files.certificate.stat().st_mtime_ns
    again = tls_files(config, "web")
    assert again is not None and again.role == "web"
    assert files.certificate.stat().st_mtime_ns == made  # not made again


def test_processes_starting_at_once_make_one_set(tmp_path: Path):
    with ThreadPoolExecutor(4) as pool:
        list(pool.map(lambda _: ensure_user_pki(tmp_path / "tls"), range(4)))
    ca = x509.load_pem_x509_certificate((tmp_path / "tls/ca.pem").read_bytes())
    for role in ROLES:
        cert = x509.load_pem_x509_certificate((tmp_path / f"tls/{role}.pem").read_bytes())
        cert.verify_directly_issued_by(ca)  # raises unless this CA signed it


def test_an_expired_set_is_made_again(tmp_path: Path):
    make_run_pki(tmp_path / "tls", valid_days=0)  # expires now: inside the one-day margin
    before = (tmp_path / "tls/ca.pem").read_bytes()
    ensure_user_pki(tmp_path / "tls")
    after = x509.load_pem_x509_certificate((tmp_path / "tls/ca.pem").read_bytes())
    assert (tmp_path / "tls/ca.pem").read_bytes() != before
    assert after.not_valid_after_utc > datetime.datetime.now(datetime.UTC) + datetime.timedelta(
        days=300
    )


def test_plain_tcp_is_said_not_implied(tmp_path: Path):
    plain = load_config(None, ["bridge.endpoint=tcp/127.0.0.1:7447"])
    assert tls_files(plain, "bridge") is None
    with pytest.raises(ConfigError, match="bridge.endpoint.*not TLS"):
        tls_files(load_config(None, ["bridge.endpoint=tcp/127.0.0.1:7447",
                                     f"bridge.tls_dir={tmp_path}"]), "bridge")  # fmt: skip


def test_only_the_controller_may_reset_and_only_the_bridge_may_publish_state():
    def allowed(own: str, peer: str, message: str, flow: str, key: str) -> bool:
        acl = access_control(own)
        policy = next(p for p in acl["policies"] if p["subjects"] == [peer])
        rules = [r for r in acl["rules"] if r["id"] in policy["rules"]]
        return any(message in r["messages"] and flow in r["flows"]
                   and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])
                   for r in rules)  # fmt: skip

    estop, stop = keys.key("twin", keys.CMD_ESTOP), keys.key("twin", keys.CMD_STOP)
    joints = keys.key("twin", keys.STATE_JOINTS)
    assert access_control("bridge")["default_permission"] == "deny"
    assert allowed("bridge", "controller", "put", "ingress", estop)
    assert not allowed("bridge", "web", "put", "ingress", estop)
    assert allowed("bridge", "web", "put", "ingress", stop)
    assert not allowed("bridge", "web", "put", "ingress", keys.key("twin", keys.CMD_ACK))
    assert not allowed("controller", "web", "put", "ingress", joints)
    assert allowed("controller", "bridge", "put", "ingress", joints)
    assert allowed("bridge", "web", "put", "egress", keys.key("twin", keys.CAMERA_FRAME))
    assert set(RIGHTS) == set(ROLES)


@pytest.mark.parametrize("role,arrives", [("controller", True), ("web", False)])
def test_a_peers_certificate_decides_what_reaches_the_bridge(
    tmp_path: Path, role: str, arrives: bool
):
    d = make_run_pki(tmp_path / "tls")
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    bridge = open_session(SessionSettings(listen=(endpoint,), tls=TlsFiles.of(d, "bridge")))
    got = threading.Event()
    try:
        bridge.declare_subscriber(keys.any_version_key("twin", keys.CMD_JOINTS),
                                  lambda _: got.set())  # fmt: skip
        # The peer's own session-side rules off: what a subverted process could send.
        files = TlsFiles.of(d, role)
        peer = open_session(SessionSettings(connect=(endpoint,), tls=TlsFiles(
            files.ca, files.certificate, files.key)))  # fmt: skip
        try:
            deadline = time.monotonic() + (5.0 if arrives else 2.0)
            while not got.is_set() and time.monotonic() < deadline:
                peer.put(keys.key("twin", keys.CMD_JOINTS), b"\x00\x01\x00\x00")
                time.sleep(0.05)
        finally:
            peer.close()
    finally:
        bridge.close()
    assert got.is_set() == arrives


def test_the_user_directory_is_private(tmp_path: Path):
    d = ensure_user_pki(tmp_path / "tls")
    assert os.stat(d).st_mode & 0o077 == 0
