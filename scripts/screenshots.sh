#!/usr/bin/env bash
# The console's screenshots in docs/console.md, regenerated: bench/bench_console.py at 1280x800
# and at 1920x1080 (an `octscan demo` scanning the paper's circle, Debian's chromium) writes the
# operate view mid-scan and the engineer tab of each size to docs/img/ (or the folder given).
#   bash scripts/screenshots.sh [OUT_DIR]
# Builds the console first (scripts/console.sh). Runs at the lowest CPU priority: it shares the
# machine with whatever else runs, as the bench does.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-$root/docs/img}"
python="${OCTSCAN_PYTHON:-$root/.venv/bin/python}"
bash "$root/scripts/console.sh"
for size in 1280x800 1920x1080; do
  rm -f "$out/console_tracking_${size}.jpg" "$out/console_engineer_${size}.jpg"
  # (its exit status says whether the frame-rate targets were met: not this script's concern)
  nice -n 19 "$python" "$root/bench/bench_console.py" --seconds 3 \
    --width "${size%x*}" --height "${size#*x}" --screenshots "$out" >/dev/null || true
  for name in console_tracking console_engineer; do
    [[ -f "$out/${name}_${size}.jpg" ]] || { echo "no $out/${name}_${size}.jpg" >&2; exit 1; }
  done
  echo "wrote $out/console_tracking_${size}.jpg and console_engineer_${size}.jpg"
done
