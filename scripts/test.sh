#!/usr/bin/env bash
# Every test: lint, type checks, then pytest (the browser tests included). Installs what it needs
# first: Python packages (scripts/bootstrap.sh), the console's npm packages and its build
# (scripts/console.sh), Debian's chromium (scripts/browser.sh).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
source "$root/scripts/console.sh"
source "$root/scripts/browser.sh"
cd "$root"
ruff check backend tests bench
mypy
python -m pytest "$@"
