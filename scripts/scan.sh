#!/usr/bin/env bash
# The main job: the paper's circle scan on the kinematic simulation, with its figures and metrics
# in out/circle/ (metrics.json, timeline.csv, scan.png), and Table I in out/table1/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
cd "$root"
octscan sim table1 --out out/table1 >/dev/null
cat out/table1/table1.md
octscan sim run --out out/circle "$@"
