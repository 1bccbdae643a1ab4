#!/usr/bin/env bash
# The main job, headless (the console comes later):
# - Table I in out/table1/;
# - the paper's circle scan on the kinematic simulation: out/circle/ (metrics.json, timeline.csv,
#   scan.png);
# - the same scan through the digital twin, an `octscan bridge-sim` process driven over zenoh in
#   lock-step: out/circle-twin/;
# - the same circle with the loop closed through the twin's images (markers, registration, OCT
#   contact, board; backlash, length and J_c errors on): out/circle-images/, and pictures of what
#   perception sees mid-scan (the paper's Fig. 5): out/perception/;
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
octscan sim run --out out/circle-images --set perception.mode=images >/dev/null
octscan perception samples --out out/perception
python - <<'PY'
import json
runs = [json.load(open(f"out/{d}/metrics.json")) for d in ("circle", "circle-twin", "circle-images")]
print(f"{'circle scan':28s} {'in process':>12s} {'twin over zenoh':>16s} {'through images':>15s}")
for key in ("steps", "image_err_px_mean", "image_err_px_max", "err3d_mm_mean", "contact_ratio",
            "path_coverage", "wall_time_s"):
    print(f"{key:28s} {runs[0][key]:12.4g} {runs[1][key]:16.4g} {runs[2][key]:15.4g}")
PY
