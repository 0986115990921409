#!/usr/bin/env bash
# Runs the whole test suite: sets up on first use (scripts/setup.sh), then the lint and type gates
# (scripts/lint.sh: ruff check, ruff format --check, mypy), then pytest. A failing gate fails the
# command before pytest runs.
# With no arguments pytest runs in two stages: every test without a realtime stack on two workers
# (pytest-xdist: -n 2 --dist loadgroup; each worker reserves its own ROS domain; groups in
# tests/conftest.py keep a file's tests on one worker so its module fixtures run once), then the
# tests marked `realtime` (wall-clock rates, ages, watchdogs) in one process, alone. With
# arguments (a selection) it is one pytest run on two workers.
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
workers="${CDPR_TEST_WORKERS:-2}"
if [ "$#" -gt 0 ]; then  # a selection of the user's: one pytest run (xdist groups as below)
    exec python -m pytest tests -n "$workers" --dist loadgroup "$@"
fi
# Everything: the tests without realtime stacks on $workers workers, then the realtime ones in one
# process with nothing else of the suite beside them (tests/conftest.py: REALTIME_FILES).
status=0
python -m pytest tests -n "$workers" --dist loadgroup -m "not realtime" || status=$?
python -m pytest tests -m realtime || { rc=$?; [ "$status" -ne 0 ] || status=$rc; }
exit "$status"
