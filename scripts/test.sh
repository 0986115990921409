#!/usr/bin/env bash
# Runs the whole test suite: sets up on first use (scripts/setup.sh), then the lint and type gates
# (scripts/lint.sh: ruff check, ruff format --check, mypy), then pytest. A failing gate fails the
# command before pytest runs.
# Extra arguments go to pytest (e.g. scripts/test.sh -k wrapping -x). Tiers (markers in pytest.ini):
# no DDS or node processes: -m "not ros"; fast (also without the long closed-loop statistics):
# -m "not ros and not slow".
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
"$root/scripts/setup.sh" test
"$root/scripts/install-test-deps.sh"
# shellcheck disable=SC1091
. "$root/scripts/env.sh"
cd "$root"
if ! "$root/scripts/lint.sh"; then
    echo "scripts/test.sh: lint/type gates failed (scripts/lint.sh); not running pytest" >&2
    exit 1
fi
exec python -m pytest tests "$@"
