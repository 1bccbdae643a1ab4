#!/usr/bin/env bash
# Create .venv and install octscan with its test extras; re-run only when pyproject.toml changes.
# Sourced by scripts/scan.sh and scripts/test.sh; needs python3 >= 3.11 and access to PyPI.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
python="${PYTHON:-python3}"
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  echo "octscan needs Python >= 3.11 (found: $("$python" --version 2>&1))" >&2
  exit 1
fi
[[ -x "$venv/bin/python" ]] || "$python" -m venv "$venv"
stamp="$venv/.octscan-installed"
want="$(sha256sum "$root/pyproject.toml" | cut -d' ' -f1)"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$want" ]]; then
  echo "installing octscan and its dependencies into .venv ..." >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$root[test]"
  # Compile the controller's numba kernel once, into its cache (a few seconds).
  "$venv/bin/python" -c "from octscan.control.polish import warm_up; warm_up()"
  echo "$want" > "$stamp"
fi
export PATH="$venv/bin:$PATH"
