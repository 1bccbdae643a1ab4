"""Worker processes: heavy work off the service's GIL, each job within its time budget."""

from __future__ import annotations

import time

import pytest

from octscan.scan.path_check import not_checked
from octscan.workers import Job, WorkerFailed, WorkerProcess, WorkerTimeout


@pytest.fixture
def worker():
    w = WorkerProcess("octscan-test-worker")
    yield w
    w.close()


def test_a_job_runs_in_another_process_and_returns_its_value(worker: WorkerProcess) -> None:
    import os

    pid = worker.run(Job("os", "getpid", {}), timeout_s=30)
    assert isinstance(pid, int) and pid != os.getpid()
    assert worker.run(Job("os", "getpid", {}), timeout_s=30) == pid  # the same worker, kept


def test_a_job_past_its_budget_is_killed_and_the_next_one_gets_a_fresh_worker(
    worker: WorkerProcess,
) -> None:
    first = worker.run(Job("os", "getpid", {}), timeout_s=30)
    t0 = time.monotonic()
    with pytest.raises(WorkerTimeout, match="budget of 0.5 s"):
        worker.run(Job("subprocess", "run", {"args": ["sleep", "30"]}), timeout_s=0.5)
    assert time.monotonic() - t0 < 10  # told at its budget, not when the job would have ended
    assert worker.timeouts == 1
    assert worker.run(Job("os", "getpid", {}), timeout_s=30) != first


def test_a_worker_grown_past_its_memory_bound_is_replaced_after_its_job() -> None:
    """What a job leaves behind in its worker (caches, a fragmented heap) does not pile up: past
    ``max_rss_mb`` the worker is replaced, the answer still given."""
    worker = WorkerProcess("octscan-test-rss", max_rss_mb=200)
    try:
        first = worker.run(Job("os", "getpid", {}), timeout_s=30)
        assert worker.recycled == 0
        # 300 MB kept in the worker (as a library's cache would be).
        assert worker.run(Job("octscan.workers", "hold_mb", {"mb": 300}), timeout_s=60) is None
        assert worker.recycled == 1
        assert worker.run(Job("os", "getpid", {}), timeout_s=30) != first
        assert (worker.rss_mb() or 0) < 200
    finally:
        worker.close()


def test_a_job_s_garbage_goes_back_to_the_system_before_its_answer() -> None:
    """300 MB allocated in small blocks by a job, which keeps one in 64 (5 MB) and frees the
    rest: glibc would keep them resident around the kept ones (measured: +300 MB); the worker
    hands the free pages back after the job, so its RSS is what it holds."""
    worker = WorkerProcess("octscan-test-release", release_memory=True)
    try:
        worker.run(Job("os", "getpid", {}), timeout_s=30)
        before = worker.rss_mb() or 0.0
        assert worker.run(Job("octscan.workers", "churn_mb", {"mb": 300}), timeout_s=60) is None
        after = worker.rss_mb() or 0.0
        assert after < before + 50, (before, after)  # the 5 MB it keeps, not the 300
        assert worker.recycled == 0  # not replaced: trimmed
    finally:
        worker.close()


def test_a_job_that_raises_names_the_error_and_the_worker_goes_on(worker: WorkerProcess) -> None:
    with pytest.raises(WorkerFailed, match="ModuleNotFoundError") as info:
        worker.run(Job("octscan.workers", "import_modules",
                       {"names": ["octscan.no_such_module"]}), timeout_s=30)  # fmt: skip
    assert "Traceback" in info.value.worker_traceback
    assert worker.run(Job("os", "getpid", {}), timeout_s=30) > 0


def test_a_path_check_in_its_worker_answers_within_its_budget_and_says_what_it_left() -> None:
    """A path near an image corner takes tens of seconds to check whole: within a budget the
    check answers in time, the points it did not reach are "not checked"."""
    from octscan.config import load_config
    from octscan.scan.scan_path import build_path
    from octscan.scan.scenario import build_scenario

    config = load_config(None)
    base = build_scenario(config)
    corner = [[320.0, 240.0], [40.0, 440.0], [600.0, 440.0], [600.0, 40.0]]
    path = build_path(base, corner, base.q_initial, None)
    worker = WorkerProcess("octscan-test-check", warm_modules=("octscan.scan.path_check",))
    try:
        worker.start()
        job = Job(
            "octscan.scan.path_check",
            "check_in_worker",
            {"config": config.model_dump(mode="json"), "path": path, "time_budget_s": 1.0},
        )
        worker.run(job, timeout_s=60)  # the first builds the worker's scenario
        t0 = time.monotonic()
        check = worker.run(job, timeout_s=30)
        took_s = time.monotonic() - t0
    finally:
        worker.close()
    print(f"\ncorner path of {len(path.axis_c0_mm)} points checked in {took_s:.2f} s: "
          f"{check['steps']} steps, {check['stretches'][-1]['reason']!r} last")  # fmt: skip
    assert took_s < 1.0 + 4.0  # the budget, and a loose bound for the round trip on a busy CI
    assert len(check["per_point"]) == len(path.axis_c0_mm)
    last = check["stretches"][-1]
    assert not last["reachable"] and "time budget of 1 s" in last["reason"]


def test_a_check_that_could_not_run_leaves_every_point_not_checked() -> None:
    check = not_checked(7, "not checked (the worker died)", 0.1)
    assert [(s.first, s.last, s.reachable) for s in check.stretches] == [(0, 6, False)]
    assert check.reachable_fraction == 0.0 and len(check.per_point) == 7


def test_malloc_arenas_are_capped_unless_the_environment_says_otherwise(monkeypatch):
    import platform

    from octscan.heap import limit_arenas

    monkeypatch.setenv("MALLOC_ARENA_MAX", "4")
    assert limit_arenas() is False  # the operator's choice stands
    monkeypatch.delenv("MALLOC_ARENA_MAX")
    assert limit_arenas() is (platform.libc_ver()[0] == "glibc")


def test_the_report_worker_warms_up_with_a_figure_drawn():
    """Its warm-up's answer is dropped, so a warm-up that fails would go unseen: run it here."""
    import sys

    from octscan.scan.report import warm_figures

    warm_figures()
    assert "matplotlib.pyplot" in sys.modules
