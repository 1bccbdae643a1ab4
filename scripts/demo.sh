#!/usr/bin/env bash
# The main job: the octscan service on the digital twin (`octscan demo`), on 127.0.0.1.
# Prints the URLs: the API (with its interactive docs at /docs) and the 3D view. Scan from
# another terminal with `.venv/bin/octscan scan --path examples/paths/polyline.json --wait`,
# or through the API. Arguments go to `octscan demo` (e.g. --port 8001, --set perception.mode=images).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
cd "$root"
exec octscan demo "$@"
