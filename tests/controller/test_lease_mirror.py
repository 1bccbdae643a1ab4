"""The control lease as the controller mirrors it from the web process (controller/api.py).

Silent for longer than ``controller.lease_silent_after_s``, nobody holds it and a running scan
pauses; the pause's event then says it was the silence, and how late the last word came, so a
slow web process is told apart from an empty lease.
"""

from __future__ import annotations

import time

from octscan.controller.api import LeaseMirror


def test_a_fresh_word_names_its_holder_and_how_long_it_travelled():
    mirror = LeaseMirror(enable_timeout_s=0.5, silent_after_s=0.2)
    assert mirror.holder() is None and mirror.free_reason() == "no one holds the control lease"
    mirror.update("local operator", enable_lost=False, sent_s=time.time() - 0.05)
    assert mirror.holder() == "local operator" and not mirror.silent()
    assert 0.05 <= mirror.max_transit_s < 1.0


def test_a_silent_web_process_frees_the_lease_and_the_reason_says_so():
    mirror = LeaseMirror(enable_timeout_s=0.5, silent_after_s=0.2)
    mirror.update("local operator", enable_lost=False, sent_s=time.time())
    time.sleep(0.3)
    assert mirror.silent() and mirror.holder() is None
    reason = mirror.free_reason()
    assert reason.startswith("no word from the web process for 0.")
    assert "controller.lease_silent_after_s = 0.2" in reason and "to arrive" in reason


def test_an_empty_lease_said_in_time_is_not_a_silence():
    mirror = LeaseMirror(enable_timeout_s=0.5, silent_after_s=0.2)
    mirror.update(None, enable_lost=False)
    assert mirror.holder() is None and not mirror.silent()
    assert mirror.free_reason() == "no one holds the control lease"
