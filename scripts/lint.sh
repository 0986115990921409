#!/usr/bin/env bash
# Lint and type gates: ruff check (lint rules), ruff format --check (formatting), mypy (strict on
# the pure cores). Configuration: pyproject.toml. Sets up the test requirements on first use.
# Extra arguments go to `ruff check` (e.g. scripts/lint.sh --statistics). Exit status: non-zero
# when any gate fails; all three always run.
set -uo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
"$root/scripts/setup.sh" test >/dev/null || exit 1
# shellcheck disable=SC1091
. "$root/scripts/env.sh"
cd "$root"
status=0
echo "== ruff check";          python -m ruff check "$@" . || status=1
echo "== ruff format --check"; python -m ruff format --check . || status=1
echo "== mypy (pure cores)";   python -m mypy || status=1
exit $status
