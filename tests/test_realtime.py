"""Scheduling (octscan.realtime): what the controller and the twin ask of the kernel, and get.

Each check runs in a fresh interpreter: a thread raised to a real-time priority must not stay so
in the test runner.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from octscan.processes import free_loopback_port

needs_rt = pytest.mark.skipif(
    not hasattr(os, "sched_setscheduler") or os.geteuid() != 0,
    reason="a real-time priority needs root or CAP_SYS_NICE",
)


def _run(code: str) -> dict:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


REALTIME_PROCESS = """
    import json, os, threading, time
    from octscan.bridge.transport import SessionSettings, open_session
    from octscan.realtime import FIFO_PRIORITY, RealtimeThreads, raise_thread_priority
    endpoint = "tcp/127.0.0.1:{port}"
    a = open_session(SessionSettings(listen=(endpoint,)))
    b = open_session(SessionSettings(connect=(endpoint,)))
    clock_ready, stop = threading.Event(), threading.Event()
    def clock():
        raise_thread_priority()
        clock_ready.set()
        stop.wait()
    t = threading.Thread(target=clock)
    t.start()
    clock_ready.wait()
    time.sleep(0.5)  # the link opens: zenoh starts its link threads
    threads = RealtimeThreads()
    n = threads.raise_new(0.0)
    again = threads.raise_new(0.0)  # within every_s: not looked at again
    later = threading.Thread(target=stop.wait)  # a thread started after the first pass
    later.start()
    n_later = threads.raise_new(5.0)
    def policy(tid):
        return [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]
    out = {{"n": n, "again": again, "n_later": n_later, "fifo": os.SCHED_FIFO,
           "names": sorted(threads.raised.values()),
           "all": [policy(int(x)) for x in os.listdir("/proc/self/task")],
           "clock": policy(t.native_id), "later": policy(later.native_id),
           "describe": threads.describe()}}
    stop.set()
    print(json.dumps(out))
"""


@needs_rt
def test_every_thread_of_a_real_time_process_runs_at_a_real_time_priority_clocks_above():
    said = _run(REALTIME_PROCESS.format(port=free_loopback_port()))
    fifo = said["fifo"]
    # zenoh's link threads and Python's, the main one included; the clock keeps its own.
    assert said["n"] >= 4 and said["again"] == 0, said
    # A thread started later by a raised one inherits its priority: nothing left to raise.
    assert said["n_later"] == 0, said
    assert any(n.startswith("rx-") for n in said["names"]), said["names"]
    assert any(n.startswith("tx-") for n in said["names"]), said["names"]
    assert all(p[0] == fifo for p in said["all"]), said["all"]
    assert said["clock"] == [fifo, 10] and said["later"] == [fifo, 2], said
    assert said["describe"].endswith("threads at real-time priority 2")


WORKER = """
    import json, os
    from octscan.realtime import raise_thread_priority
    from octscan.workers import Job, WorkerProcess
    raise_thread_priority()  # the caller: a real-time thread, as the controller's
    worker = WorkerProcess("probe")
    try:
        policy = worker.run(Job("octscan.realtime", "scheduling", {{}}), 60.0)
    finally:
        worker.close()
    print(json.dumps({{"policy": policy}}))
"""


@needs_rt
def test_a_worker_started_by_a_real_time_thread_runs_at_an_ordinary_priority():
    # Reports, path checks and the twin's renders are heavy: never above the browser.
    said = _run(WORKER.format())
    assert said["policy"].startswith("normal"), said


WEB_PROCESS = """
    import json, os, threading, time
    from octscan.realtime import RealtimeThreads
    stop = threading.Event()
    heavy = threading.Thread(target=stop.wait, name="octscan-scene3d")
    heavy.start()
    threads = RealtimeThreads(every_s=0.05, priority=1, ordinary=("octscan-scene3d",))
    threads.raise_new(0.0)
    # Started by a raised thread (this one): it begins at an ordinary priority ...
    child = threading.Thread(target=stop.wait, name="AnyIO worker thread")
    child.start()
    def policy(tid):
        return [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]
    at_start = policy(child.native_id)
    # ... and the keeper raises it within every_s; the ordinary one it leaves alone.
    keeper_stop = threading.Event()
    threads.keep_raising(keeper_stop)
    deadline = time.monotonic() + 10
    while policy(child.native_id)[0] == os.SCHED_OTHER and time.monotonic() < deadline:
        time.sleep(0.01)
    # An ordinary thread that got a real-time priority anyway is put back.
    os.sched_setscheduler(heavy.native_id, os.SCHED_FIFO, os.sched_param(1))
    while policy(heavy.native_id)[0] != os.SCHED_OTHER and time.monotonic() < deadline:
        time.sleep(0.01)
    out = {{"main": policy(threading.get_native_id()), "child_at_start": at_start,
           "child": policy(child.native_id), "heavy": policy(heavy.native_id),
           "lowered": sorted(set(threads.lowered.values())), "fifo": os.SCHED_FIFO,
           "reset": os.SCHED_RESET_ON_FORK, "describe": threads.describe()}}
    keeper_stop.set()
    stop.set()
    print(json.dumps(out))
"""


@needs_rt
def test_the_web_process_raises_its_light_threads_and_leaves_the_3d_updater_ordinary():
    said = _run(WEB_PROCESS.format())
    fifo_reset = said["fifo"] | said["reset"]
    assert said["main"] == [fifo_reset, 1], said
    assert said["child_at_start"] == [0, 0], said  # SCHED_OTHER: not inherited
    assert said["child"] == [fifo_reset, 1], said  # raised by the keeper
    assert said["heavy"] == [0, 0] and said["lowered"] == ["octscan-scene3d"], said
    assert "(not octscan-scene3d)" in said["describe"], said
