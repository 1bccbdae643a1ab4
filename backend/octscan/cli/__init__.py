"""The ``octscan`` command line: headless scans, Table I, configuration.

    octscan --version
    octscan sim run    [--config FILE] [--set KEY=VALUE ...] [--out DIR]
    octscan sim table1 [--config FILE] [--set KEY=VALUE ...] [--out DIR] [--seeds N]
                       [--tissues rigid,penetrable]
    octscan config show [--config FILE] [--set KEY=VALUE ...]
    octscan bridge-sim [--config FILE] [--set KEY=VALUE ...] [--lockstep] [--endpoint E]
                       [--duration S]
    octscan twin samples --out DIR
    octscan perception samples --out DIR [--step N]
    octscan serve [--config FILE] [--set KEY=VALUE ...] [--host H] [--port P]
    octscan demo  [--config FILE] [--set KEY=VALUE ...] [--port P]
    octscan scan --path FILE [--server URL] [--wait]
    octscan home [--server URL] [--no-wait]
    octscan replay FILE [--set KEY=VALUE ...] [--tol X] [--json OUT]

A problem with the input prints one line ``octscan: error: ...`` on stderr and exits with 2;
a scan that runs prints its metrics as one JSON object, the last line on stdout. ``octscan scan
--wait`` exits 0 only when the path is done (1 when it stalled, faulted or was aborted), and
prints its progress on stderr while it waits; ``octscan home`` exits 0 once the robot is back at
``robot.q_initial``, 1 when the motion stopped before.
"""

from __future__ import annotations

import sys

from octscan.cli.common import EXIT_USAGE
from octscan.cli.local import (
    cmd_bridge_sim,
    cmd_config_show,
    cmd_perception_samples,
    cmd_replay,
    cmd_sim_run,
    cmd_sim_table1,
    cmd_twin_samples,
)
from octscan.cli.parser import build_parser
from octscan.cli.remote import cmd_home, cmd_scan
from octscan.cli.serving import cmd_controller, cmd_demo, cmd_serve, cmd_token_add
from octscan.errors import OctscanError
from octscan.heap import limit_arenas


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``octscan`` console script."""
    limit_arenas()  # before the command's threads (octscan.heap: what a long run keeps)
    args = build_parser(__doc__.split("\n")[0]).parse_args(argv)
    handlers = {
        ("sim", "run"): cmd_sim_run,
        ("sim", "table1"): cmd_sim_table1,
        ("config", "show"): cmd_config_show,
        ("bridge-sim", "None"): cmd_bridge_sim,
        ("twin", "samples"): cmd_twin_samples,
        ("perception", "samples"): cmd_perception_samples,
        ("controller", "None"): cmd_controller,
        ("serve", "None"): cmd_serve,
        ("demo", "None"): cmd_demo,
        ("scan", "None"): cmd_scan,
        ("home", "None"): cmd_home,
        ("replay", "None"): cmd_replay,
        ("token", "add"): cmd_token_add,
    }
    sub = (
        getattr(args, "sim_command", None)
        or getattr(args, "config_command", None)
        or getattr(args, "twin_command", None)
        or getattr(args, "perception_command", None)
        or getattr(args, "token_command", None)
    )
    key = (str(args.command), str(sub))
    try:
        return handlers[key](args)
    except OctscanError as exc:
        print(f"octscan: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("octscan: interrupted", file=sys.stderr)
        return 130
