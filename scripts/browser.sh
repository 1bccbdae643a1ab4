#!/usr/bin/env bash
# Debian's Chromium for the console's browser tests (Playwright drives it; no browser download).
# Sourced by scripts/test.sh. Uses apt-get (as root, or through sudo) when /usr/bin/chromium is
# missing; OCTSCAN_CHROMIUM names another Chromium binary.
set -euo pipefail
chromium="${OCTSCAN_CHROMIUM:-/usr/bin/chromium}"
if [[ ! -x "$chromium" ]]; then
  echo "installing Debian's chromium for the browser tests ..." >&2
  sudo=""
  [[ "$(id -u)" == 0 ]] || sudo="sudo"
  DEBIAN_FRONTEND=noninteractive $sudo apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends chromium >/dev/null
fi
export OCTSCAN_CHROMIUM="$chromium"
