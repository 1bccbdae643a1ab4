#!/usr/bin/env bash
# The Debian packages the tests need beyond Python and Node: Chromium for the console's browser
# tests (Playwright drives it; no browser download) and openssl, whose CLI makes the test
# certificates of the zenoh TLS tests (scripts/zenoh_certs.sh).
# Sourced by scripts/test.sh. Uses apt-get (as root, or through sudo) for what is missing;
# OCTSCAN_CHROMIUM names another Chromium binary.
set -euo pipefail
chromium="${OCTSCAN_CHROMIUM:-/usr/bin/chromium}"
missing=()
[[ -x "$chromium" ]] || missing+=(chromium)
command -v openssl >/dev/null || missing+=(openssl)
if ((${#missing[@]})); then
  echo "installing Debian's ${missing[*]} for the tests ..." >&2
  sudo=""
  [[ "$(id -u)" == 0 ]] || sudo="sudo"
  DEBIAN_FRONTEND=noninteractive $sudo apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
export OCTSCAN_CHROMIUM="$chromium"
