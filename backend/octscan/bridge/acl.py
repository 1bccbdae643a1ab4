"""Who may say what on the bus: zenoh access control for the three processes of one machine.

With mutual TLS (:mod:`octscan.bridge.pki`) a session without a certificate of the run's CA does
not connect. Access control then separates the roles that do: each process's session drops,
deny by default, every message from a peer that the peer's role may not send, and every message
to a peer that its role may not receive. The peer's role is the common name of the certificate
its TLS handshake proved (``octscan-<role>``), which it cannot choose.

=============  ==========================================================================
role           may
=============  ==========================================================================
bridge         publish state, images, heartbeat, status, faults, truth; serve ``sim/step``;
               hold the token ``alive/bridge``; read the commands and the backend's heartbeat
controller     command (``cmd/**``: joints, E-stop engage and reset, hold, acknowledge),
               publish its heartbeat and its own state (``controller/*``), ask ``sim/step``,
               serve ``controller/q/*``; read every bridge stream
web            read every bridge stream and the controller's; ask ``controller/q/*``
               (requests the controller checks: signed, leased); engage the E-stop on
               ``cmd/stop`` (minor 2), nothing else: it cannot reset, acknowledge or move
=============  ==========================================================================

So a process that holds the web's certificate (the one facing browsers) can neither move the
robot nor reset its E-stop, nor feed the controller a joint state. The same table, applied by
every process to its peers, is :func:`access_control`; ``configs/zenoh/secure/router.json5``
applies the same idea on a router across hosts.

Zenoh's ACL names the message kinds: ``put``, ``declare_subscriber``, ``query``,
``declare_queryable``, ``reply``, ``liveliness_token``, ``declare_liveliness_subscriber``,
``liveliness_query``. "ingress" is what a peer sends to this session, "egress" what this
session sends to it; a rule allows a message when one of its key expressions includes the
message's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from octscan.bridge import keys

_BRIDGE_OUT = tuple(
    s.suffix for s in keys.STREAMS if s.direction == "bridge->backend"
)  # state/joints, camera/frame, oct/bscan, heartbeat/bridge, status, fault, sim/truth
_CONTROLLER_OWN = ("controller/state", "controller/telemetry", "controller/overlay",
                   "controller/event")  # fmt: skip


@dataclass(frozen=True)
class Rights:
    """What one role may do, as key suffixes under ``octscan/*/*/``."""

    publishes: tuple[str, ...] = ()
    reads: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    watches: tuple[str, ...] = ()


RIGHTS: dict[str, Rights] = {
    "bridge": Rights(
        publishes=_BRIDGE_OUT,
        reads=("cmd/**", keys.HEARTBEAT_BACKEND),
        serves=(keys.SIM_STEP,),
        tokens=(keys.LIVELINESS_BRIDGE,),
        watches=(keys.LIVELINESS_BACKEND,),
    ),
    "controller": Rights(
        publishes=("cmd/**", keys.HEARTBEAT_BACKEND, *_CONTROLLER_OWN),
        reads=_BRIDGE_OUT,
        queries=(keys.SIM_STEP,),
        serves=("controller/q/*",),
        tokens=(keys.LIVELINESS_BACKEND, "alive/controller"),
        watches=(keys.LIVELINESS_BRIDGE,),
    ),
    "web": Rights(
        publishes=(keys.CMD_STOP,),
        reads=(*_BRIDGE_OUT, *_CONTROLLER_OWN),
        queries=("controller/q/*",),
        watches=(keys.LIVELINESS_BRIDGE, "alive/controller"),
    ),
}


def _keys(suffixes: tuple[str, ...]) -> list[str]:
    return [f"octscan/*/*/{s}" for s in suffixes]


def _peer_rules(peer: str, r: Rights) -> list[dict[str, Any]]:
    """The rules for messages from and to a peer of role ``peer``, as this session sees them."""
    # (message kinds, flow, the peer's rights that allow them)
    table: list[tuple[tuple[str, ...], str, tuple[str, ...]]] = [
        (("put",), "ingress", r.publishes),
        (("put",), "egress", r.reads),
        (("declare_subscriber",), "ingress", r.reads),
        # This session's subscribers, told to the peer: only where the peer may publish.
        (("declare_subscriber",), "egress", r.publishes),
        (("query",), "ingress", r.queries),
        (("query",), "egress", r.serves),
        (("declare_queryable",), "ingress", r.serves),
        (("declare_queryable",), "egress", r.queries),
        (("reply",), "ingress", r.serves),
        (("reply",), "egress", r.queries),
        (("liveliness_token",), "ingress", r.tokens),
        (("liveliness_token",), "egress", r.watches),
        (("declare_liveliness_subscriber", "liveliness_query"), "ingress", r.watches),
        (("declare_liveliness_subscriber", "liveliness_query"), "egress", r.tokens),
    ]
    rules = []
    for i, (messages, flow, suffixes) in enumerate(table):
        if suffixes:
            rules.append({"id": f"{peer}-{i}", "messages": list(messages), "flows": [flow],
                          "permission": "allow", "key_exprs": _keys(suffixes)})  # fmt: skip
    return rules


def access_control(own_role: str) -> dict[str, Any]:
    """The ``access_control`` section of the zenoh config of the process of ``own_role``.

    Deny by default; for each role, the messages its rights allow. A peer of the same role
    (a tool with the controller's certificate beside the controller) has that role's rights
    too. A peer with a certificate of the run's CA but another name (none is made) gets
    nothing.
    """
    if own_role not in RIGHTS:
        raise ValueError(f"no access control for role {own_role!r}: one of {sorted(RIGHTS)}")
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for peer, rights in RIGHTS.items():
        peer_rules = _peer_rules(peer, rights)
        rules += peer_rules
        subjects.append({"id": peer, "cert_common_names": [f"octscan-{peer}"]})
        policies.append({"id": f"{peer}-policy", "subjects": [peer],
                         "rules": [rule["id"] for rule in peer_rules]})  # fmt: skip
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}  # fmt: skip
