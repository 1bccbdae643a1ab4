#!/usr/bin/env bash
# Build the browser console (frontend/dist, served by the service at /). Installs its npm
# packages from the lock file first; re-runs npm only when the lock or the sources change.
# Sourced by scripts/demo.sh and scripts/test.sh; needs Node.js >= 20 with npm.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
fe="$root/frontend"
if ! command -v npm >/dev/null 2>&1 || ! node -e 'process.exit(Number(process.versions.node.split(".")[0]) < 20 ? 1 : 0)'; then
  echo "the octscan console needs Node.js >= 20 with npm (found: $(node --version 2>/dev/null || echo none))" >&2
  exit 1
fi
lock_hash="$(sha256sum "$fe/package-lock.json" | cut -d' ' -f1)"
if [[ ! -f "$fe/node_modules/.octscan-installed" || "$(cat "$fe/node_modules/.octscan-installed")" != "$lock_hash" ]]; then
  echo "installing the console's npm packages (frontend/node_modules) ..." >&2
  (cd "$fe" && npm ci --no-audit --no-fund --loglevel=error)
  echo "$lock_hash" > "$fe/node_modules/.octscan-installed"
fi
src_hash="$(cd "$fe" && cat package-lock.json tsconfig.json vite.config.ts index.html $(find src -type f | sort) | sha256sum | cut -d' ' -f1)"
if [[ ! -f "$fe/dist/.octscan-built" || "$(cat "$fe/dist/.octscan-built")" != "$src_hash" ]]; then
  echo "building the console (frontend/dist) ..." >&2
  (cd "$fe" && npm run --silent build >/dev/null)
  echo "$src_hash" > "$fe/dist/.octscan-built"
fi
