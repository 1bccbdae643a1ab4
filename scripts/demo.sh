#!/usr/bin/env bash
# The main job: the operator console on the digital twin (`octscan demo`), on 127.0.0.1.
# Open the console URL it prints (http://127.0.0.1:8000/), draw a path on the endoscope view and
# press Start. Also prints the API (interactive docs at /docs) and the 3D view. Arguments go to
# `octscan demo` (e.g. --port 8001, --set perception.mode=images).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
source "$root/scripts/console.sh"
cd "$root"
exec octscan demo "$@"
