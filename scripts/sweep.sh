#!/usr/bin/env bash
# eps x eps_bar sweep of RES-(ISS-)CLF-QP with matched PIDs on `reference` (managed), in process:
# runs/sweep/sweep.json and runs/sweep/sweep.png. Extra arguments go to `cdpr sweep`.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
# shellcheck disable=SC1091
. "$root/scripts/env.sh"
cd "$root"
python -m cdpr_bringup sweep --out runs/sweep "$@"
