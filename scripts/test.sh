#!/usr/bin/env bash
# Every test: lint, then pytest. Installs what it needs first (scripts/bootstrap.sh).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
cd "$root"
ruff check backend tests bench
mypy
python -m pytest "$@"
