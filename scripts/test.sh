#!/usr/bin/env bash
# Runs the whole test suite: sets up on first use (scripts/setup.sh), then the lint and type gates
# (scripts/lint.sh: ruff check, ruff format --check, mypy), then pytest. A failing gate fails the
# command before pytest runs.
# pytest runs on two workers (pytest-xdist: -n 2 --dist loadgroup; each worker reserves its own ROS
# domain; groups in tests/conftest.py: a file's tests stay on one worker so its module fixtures run
# once, and the files with realtime stacks form one group, run one after another).
# CDPR_TEST_WORKERS=N changes the count (0: one process, no xdist).
# Extra arguments go to pytest (e.g. scripts/test.sh -k wrapping -x). Tiers (markers in pytest.ini):
#   everything:                    scripts/test.sh
#   in-process only (no DDS, no processes; conftest refuses an unmarked test that starts one):
#                                  scripts/test.sh -m "not ros"
#   fast tier (in-process, without the multi-seed noise statistics and long closed loops):
#                                  scripts/test.sh -m "not ros and not slow"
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
exec python -m pytest tests -n "${CDPR_TEST_WORKERS:-2}" --dist loadgroup "$@"
