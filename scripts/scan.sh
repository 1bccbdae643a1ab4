#!/usr/bin/env bash
# The main job, headless (the console comes later):
# - Table I in out/table1/;
# - the paper's circle scan on the kinematic simulation: out/circle/ (metrics.json, timeline.csv,
#   scan.png);
# - the same scan through the digital twin, an `octscan bridge-sim` process driven over zenoh in
#   lock-step: out/circle-twin/;
# - sample images of the twin (endoscope view, B-scans in the three contact states): out/twin/.
# Arguments go to the first circle scan (e.g. --set sim.normal_noise_cone_deg=33).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
cd "$root"
octscan sim table1 --out out/table1 >/dev/null
cat out/table1/table1.md
octscan sim run --out out/circle "$@" >/dev/null
octscan twin samples --out out/twin
octscan sim run --out out/circle-twin --set sim.transport=bridge --set twin.time_mode=lockstep \
  >/dev/null
python - <<'PY'
import json
a = json.load(open("out/circle/metrics.json"))
b = json.load(open("out/circle-twin/metrics.json"))
print(f"{'circle scan':28s} {'in process':>12s} {'twin over zenoh':>16s}")
for key in ("steps", "image_err_px_mean", "err3d_mm_mean", "path_coverage", "wall_time_s"):
    print(f"{key:28s} {a[key]:12.4g} {b[key]:16.4g}")
PY
