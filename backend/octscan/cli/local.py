"""The commands that run here: sim run, sim table1, bridge-sim, samples, replay, config show."""

from __future__ import annotations

import argparse
import json
import sys

from octscan.cli.common import EXIT_NOT_DONE, freeze_heap, print_json_last
from octscan.config import Config, load_config
from octscan.errors import OctscanError


def cmd_sim_run(args: argparse.Namespace) -> int:
    from octscan.scan.metrics import scan_metrics
    from octscan.scan.scenario import build_scenario
    from octscan.sim.runner import run_scan

    config = load_config(args.config, args.overrides)
    scenario = build_scenario(config)
    freeze_heap()
    result = run_scan(scenario)
    metrics = scan_metrics(result)
    if args.out is not None:
        from octscan.sim.outputs import write_scan_outputs

        for path in write_scan_outputs(result, metrics, args.out):
            print(f"wrote {path}", file=sys.stderr)
    print_json_last(metrics)
    if not metrics["done"]:
        # The metrics are printed (and written) all the same; the exit code says the path was
        # not scanned to its end, as ``octscan scan --wait`` does.
        print(f"octscan sim run: the path was not done: {metrics['stopped_by'] or 'stopped'}",
              file=sys.stderr)  # fmt: skip
        return EXIT_NOT_DONE
    return 0


TISSUES = ("rigid", "penetrable", "compliant")


def _tissues(text: str | None, default: str) -> list[str]:
    """--tissues: the sim.tissue values named, in order, without repeats."""
    if text is None:
        return [default]
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in names if t not in TISSUES]
    if not names or bad:
        raise OctscanError(
            f"--tissues: {', '.join(bad) or 'empty'}: expected a comma-separated list of "
            + ", ".join(TISSUES)
        )
    return list(dict.fromkeys(names))


def cmd_sim_table1(args: argparse.Namespace) -> int:
    from octscan.sim.outputs import write_json
    from octscan.sim.table1 import table1_rows, tissues_markdown

    if args.seeds < 1:
        raise OctscanError("--seeds: must be >= 1")
    config = load_config(args.config, args.overrides)
    tissues = _tissues(args.tissues, config.sim.tissue)
    freeze_heap()
    rows = [row for tissue in tissues for row in table1_rows(config, args.seeds, tissue)]
    markdown = tissues_markdown(rows)
    try:
        print(markdown)
    except BrokenPipeError:
        return 0
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_json(rows, args.out / "table1.json")
        (args.out / "table1.md").write_text(markdown + "\n")
        print(f"wrote {args.out / 'table1.json'}", file=sys.stderr)
    print_json_last({"rows": rows})
    return 0


def cmd_bridge_sim(args: argparse.Namespace) -> int:
    import time

    from octscan.realtime import TWIN_NICE, set_process_nice
    from octscan.twin.bridge_sim import BridgeSim

    overrides = list(args.overrides)
    if args.lockstep:
        overrides.append("twin.time_mode=lockstep")
    if args.endpoint is not None:
        overrides.append(f"bridge.endpoint={json.dumps(args.endpoint)}")
    if args.duration is not None and not args.duration > 0:
        raise OctscanError("--duration: must be > 0 seconds")
    config = load_config(args.config, overrides)
    priority = "as started"
    if config.twin.time_mode == "realtime":
        # Before zenoh's threads start: they inherit it (octscan.realtime.TWIN_NICE).
        priority = set_process_nice(TWIN_NICE)
    from octscan.processes import StopSignals

    stop = StopSignals()

    def log(line: str) -> None:
        print(f"octscan bridge-sim: {line}", file=sys.stderr, flush=True)

    bridge = BridgeSim(config, log=log, realtime_threads=True)
    where = config.bridge.zenoh_config or config.bridge.endpoint
    freeze_heap()
    bridge.start()
    if bridge.realtime_threads is not None:
        bridge.realtime_threads.raise_new(time.monotonic())
        priority += f", {bridge.realtime_threads.describe()}"
    log(f"robot '{config.bridge.robot_id}' on {where}, {bridge.time_mode}, {priority}")
    try:
        stop.wait(args.duration)
    finally:
        bridge.stop()
        log("stopped")
    return 0


def cmd_twin_samples(args: argparse.Namespace) -> int:
    from octscan.twin.samples import write_twin_samples

    for path in write_twin_samples(args.out):
        print(f"wrote {path}", file=sys.stderr)
    return 0


def cmd_perception_samples(args: argparse.Namespace) -> int:
    from octscan.sim.perception_samples import write_perception_samples

    written = write_perception_samples(args.out, args.step)
    if not written:
        print(f"octscan: error: the scan ended before step {args.step}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}", file=sys.stderr)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from octscan.service.replay import replay_recording

    report = replay_recording(args.file, args.overrides, args.tol)
    print(report.summary(), file=sys.stderr)
    if args.json is not None:
        report.write_json(args.json)
        print(f"wrote {args.json}", file=sys.stderr)
    print_json_last({k: v for k, v in report.to_dict().items() if k != "per_step"})
    return 0


def cmd_config_show(args: argparse.Namespace) -> int:
    config: Config = load_config(args.config, args.overrides)
    print(json.dumps(config.model_dump(mode="json"), indent=2))
    return 0
