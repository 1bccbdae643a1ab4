"""The web process put together: with the controller in a process of its own, or in this one.

``octscan serve`` (and ``octscan demo``) use :func:`remote_web`: the controller is another
process, reached over zenoh. :func:`local_web` puts a controller runtime in this process, the
web side talking to it through the same JSON (tests that reach into the runtime).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import SessionSettings
from octscan.config import Config
from octscan.controller.api import ControllerApi
from octscan.controller.auth import key_file, load_or_create_key
from octscan.controller.process import controller_session
from octscan.controller.runtime import ControllerRuntime
from octscan.perception.joint_history import JointHistory
from octscan.service.access import ControlLease
from octscan.service.controller_link import LocalController, RemoteController
from octscan.service.web import WebRuntime


@contextmanager
def remote_web(config: Config) -> Iterator[WebRuntime]:
    """The web runtime of a controller in another process (``octscan controller``)."""
    key = load_or_create_key(key_file(config))
    session = controller_session(config, "web")
    try:
        joints = JointHistory()
        client = BridgeClient(
            SessionSettings(), robot=config.bridge.robot_id, session=session, observer=True,
            subscribe_images=True,
            on_joint_state=lambda s: joints.add(s.header.stamp_ns, s.position),
        )  # fmt: skip
        c = config.controller
        link = RemoteController(session, config.bridge.robot_id, key, c.query_timeout_s,
                                c.state_period_s)  # fmt: skip
        auth = config.service.auth
        lease = ControlLease(auth.enable_timeout_s, auth.page_stall_s)
        web = WebRuntime(config, link, client, lease, joints, feed_lease=True)
        try:
            yield web
        finally:
            web.close()
            link.close()
            client.close()
    finally:
        session.close()


@contextmanager
def local_web(config: Config, recordings_dir: Path) -> Iterator[WebRuntime]:
    """A controller runtime in this process and its web runtime (``web.controller``)."""
    auth = config.service.auth
    lease = ControlLease(auth.enable_timeout_s, auth.page_stall_s)
    controller = ControllerRuntime(config, recordings_dir, lease=lease)
    try:
        link = LocalController(ControllerApi(controller))
        web = WebRuntime(config, link, controller.client, lease, controller.joints,
                         feed_lease=False)  # fmt: skip
        web.controller = controller
        try:
            yield web
        finally:
            web.close()
    finally:
        controller.close()
