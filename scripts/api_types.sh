#!/usr/bin/env bash
# The console's TypeScript types, generated from the service's OpenAPI document (the REST routes
# plus the streams' messages and the scan's states: octscan/service/openapi.py) by
# openapi-typescript (frontend/package.json). No service is started.
#
#   bash scripts/api_types.sh           # rewrite frontend/src/generated/api.ts
#   bash scripts/api_types.sh --check   # exit 1 when the committed file is not what it generates
#
# API_TYPES_TARGET: another file to write or check (the tests check a drifted copy).
# Python: $PYTHON, else .venv/bin/python, else python3; this checkout's backend goes first on
# its path. Needs frontend/node_modules (scripts/console.sh installs it); no network.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
fe="$root/frontend"
target="${API_TYPES_TARGET:-$fe/src/generated/api.ts}"
check=0
case "${1:-}" in
  --check) check=1 ;;
  "") ;;
  *) echo "usage: bash scripts/api_types.sh [--check]" >&2; exit 2 ;;
esac
python="${PYTHON:-}"
if [[ -z "$python" ]]; then
  if [[ -x "$root/.venv/bin/python" ]]; then python="$root/.venv/bin/python"; else python=python3; fi
fi
generator="$fe/node_modules/.bin/openapi-typescript"
if [[ ! -x "$generator" ]]; then
  echo "openapi-typescript is not installed in frontend/node_modules: run bash scripts/console.sh" >&2
  exit 1
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
PYTHONPATH="$root/backend${PYTHONPATH:+:$PYTHONPATH}" "$python" -m octscan.service.openapi > "$work/openapi.json"
"$generator" "$work/openapi.json" --default-non-nullable false --enum-values --root-types --root-types-no-schema-prefix \
  --output "$work/api.ts" --silent >/dev/null
if (( check )); then
  if ! cmp -s "$work/api.ts" "$target"; then
    echo "frontend/src/generated/api.ts differs from the service's schemas: run bash scripts/api_types.sh" >&2
    diff -u "$target" "$work/api.ts" | head -40 >&2 || true
    exit 1
  fi
  exit 0
fi
mkdir -p "$(dirname "$target")"
cp "$work/api.ts" "$target"
echo "wrote $target" >&2
