#!/usr/bin/env bash
# System packages the test suite needs beyond the venv: Debian's chromium (headless rendering of
# the HTML report) and iproute2 (two-host test in network namespaces). Installed only when
# missing, and only where apt-get can run (root); otherwise the tests that need them skip and say why.
set -euo pipefail
missing=()
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
command -v ip >/dev/null 2>&1 || missing+=(iproute2)
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "install-test-deps: ${missing[*]} missing and apt-get unavailable (not root?); dependent tests will skip" >&2
  exit 0
fi
echo "install-test-deps: installing ${missing[*]} (apt-get)"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
