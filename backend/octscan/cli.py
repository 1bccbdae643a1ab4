"""The ``octscan`` command line: headless scans, Table I, configuration.

    octscan sim run    [--config FILE] [--set KEY=VALUE ...] [--out DIR]
    octscan sim table1 [--config FILE] [--set KEY=VALUE ...] [--out DIR] [--seeds N]
    octscan config show [--config FILE] [--set KEY=VALUE ...]

A problem with the input prints one line ``octscan: error: ...`` on stderr and exits with 2;
a scan that runs prints its metrics as one JSON object, the last line on stdout.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
from pathlib import Path
from typing import Any

from octscan.config import Config, load_config
from octscan.errors import OctscanError

EXIT_USAGE = 2


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", type=Path, default=None, help="YAML config (default: configs/default.yaml)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key by its dotted name; VALUE is YAML (repeatable)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="octscan", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="headless scans on the kinematic simulation")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    run = sim_sub.add_parser("run", help="one closed-loop scan; prints its metrics as JSON")
    _add_config_args(run)
    run.add_argument(
        "--out", type=Path, default=None, help="write metrics, timeline and figures here"
    )
    t1 = sim_sub.add_parser("table1", help="reproduce Table I (psi = 0, 33, 62, 84 deg)")
    _add_config_args(t1)
    t1.add_argument("--out", type=Path, default=None, help="write table1.json and table1.md here")
    t1.add_argument("--seeds", type=int, default=10, help="seeds per row (default 10)")

    cfg = sub.add_parser("config", help="configuration")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True)
    show = cfg_sub.add_parser("show", help="print the resolved configuration as JSON")
    _add_config_args(show)
    return parser


def _freeze_heap() -> None:
    """Keep the garbage collector's passes short during the control loop.

    Everything allocated so far (modules, the scenario) is moved out of its reach.
    """
    gc.collect()
    gc.freeze()


def _print_json_last(data: dict[str, Any]) -> None:
    try:
        sys.stdout.write(json.dumps(data) + "\n")
        sys.stdout.flush()
    except BrokenPipeError:  # e.g. piped into `head`: the reader is gone, nothing to report
        sys.stderr.close()


def _cmd_sim_run(args: argparse.Namespace) -> int:
    from octscan.sim.metrics import scan_metrics
    from octscan.sim.runner import run_scan
    from octscan.sim.scenario import build_scenario

    config = load_config(args.config, args.overrides)
    scenario = build_scenario(config)
    _freeze_heap()
    result = run_scan(scenario)
    metrics = scan_metrics(result)
    if args.out is not None:
        from octscan.sim.outputs import write_scan_outputs

        for path in write_scan_outputs(result, metrics, args.out):
            print(f"wrote {path}", file=sys.stderr)
    _print_json_last(metrics)
    return 0


def _cmd_sim_table1(args: argparse.Namespace) -> int:
    from octscan.sim.outputs import write_json
    from octscan.sim.table1 import table1_markdown, table1_rows

    if args.seeds < 1:
        raise OctscanError("--seeds: must be >= 1")
    config = load_config(args.config, args.overrides)
    _freeze_heap()
    rows = table1_rows(config, args.seeds)
    markdown = table1_markdown(rows)
    try:
        print(markdown)
    except BrokenPipeError:
        return 0
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_json(rows, args.out / "table1.json")
        (args.out / "table1.md").write_text(markdown + "\n")
        print(f"wrote {args.out / 'table1.json'}", file=sys.stderr)
    _print_json_last({"rows": rows})
    return 0


def _cmd_config_show(args: argparse.Namespace) -> int:
    config: Config = load_config(args.config, args.overrides)
    print(json.dumps(config.model_dump(mode="json"), indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``octscan`` console script."""
    args = _parser().parse_args(argv)
    handlers = {
        ("sim", "run"): _cmd_sim_run,
        ("sim", "table1"): _cmd_sim_table1,
        ("config", "show"): _cmd_config_show,
    }
    sub = getattr(args, "sim_command", None) or getattr(args, "config_command", None)
    key = (str(args.command), str(sub))
    try:
        return handlers[key](args)
    except OctscanError as exc:
        print(f"octscan: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("octscan: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
