#!/usr/bin/env bash
# Benchmarks (scripts, not tests): speed, latency and cost of the stack, side by side with the
# alternatives. Sets up via scripts/setup.sh, runs every bench_*.py, writes bench/results.json and
# bench/results.md (bench/README.md describes each figure). About 3.5-4 minutes on 2 cores
# (the campaign throughput alone about 1-1.5 min).
#
#   scripts/bench.sh [--quick] [--no-profile]
#     --quick       fewer repeats and runs (about 1.5 minutes; noisier)
#     --no-profile  skip the pyinstrument / py-spy profiles (bench/profiles/)
#
# The stack benchmarks reserve a private ROS domain (120..200, lock file) and stop every process
# they start. The machine may be shared: results record the load average next to each figure.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
quick=0
profile=1
for arg in "$@"; do
  case "$arg" in
    --quick) quick=1 ;;
    --no-profile) profile=0 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "bench.sh: unknown option '$arg'" >&2; exit 2 ;;
  esac
done
"$root/scripts/setup.sh" bench
# shellcheck disable=SC1091
. "$root/scripts/env.sh"
cd "$root"

# Benchmark-only packages (pinned; also listed in requirements.txt once the lead adds them).
bench_pkgs=(quadprog==0.1.14 osqp==1.1.3 psutil==7.2.2 pyinstrument==5.1.3 py-spy==0.4.3)
if ! python -c 'import quadprog, osqp, psutil, pyinstrument' 2>/dev/null || ! command -v py-spy >/dev/null; then
  echo "bench: installing benchmark packages ${bench_pkgs[*]}"
  python -m pip install --disable-pip-version-check -q "${bench_pkgs[@]}"
fi

rm -rf bench/raw
mkdir -p bench/raw
start=$(date +%s)
load_start="$(cut -d' ' -f1-3 /proc/loadavg)"
if [ "$quick" = 1 ]; then
  control=(--repeat 2); alloc=(--repeat 2); plant=(--steps 300 --runs 3); stack=(--lockstep 2 --realtime 1)
  hop=(--count 300 --raw --in-process 2); campaign=(--samples 12 --repeat 1)
else
  control=(--repeat 5); alloc=(--repeat 5); plant=(--steps 1000 --runs 5); stack=(--lockstep 3 --realtime 3)
  hop=(--count 1000 --raw --in-process 4); campaign=(--samples 24 --repeat 2)
fi
echo "== control tick";        python scripts/bench_control.py "${control[@]}"
echo "== allocator solvers";   python scripts/bench_allocators.py "${alloc[@]}"
echo "== plant step, in-process RTF"; python scripts/bench_plant.py "${plant[@]}"
echo "== micro-benchmarks behind the suggestions"; python scripts/bench_micro.py
echo "== bare rclpy hop (the loop latency's yardstick)"; python scripts/bench_hop.py "${hop[@]}"
echo "== whole stack (lockstep, realtime)"; python scripts/bench_stack.py "${stack[@]}"
echo "== campaign throughput (1 and 2 Dask workers)"; python scripts/bench_campaign.py "${campaign[@]}"
if [ "$profile" = 1 ]; then
  echo "== profiles";          python scripts/bench_profile.py
fi
python scripts/bench_report.py --wall "$(( $(date +%s) - start ))" --load-start "$load_start"
echo "bench: done in $(( $(date +%s) - start )) s; see bench/results.md"
