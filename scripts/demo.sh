#!/usr/bin/env bash
# The main job: sets up on first use, then runs the paper's comparison on the reference scenario
# in lockstep (every node a separate process, every run recorded to an MCAP rosbag2) and builds
# the report: RES-ISS-CLF-QP with and without management, CLF-QP with management, PID-QP with and
# without management, and RES-ISS-CLF-QP on the "withdraw" variant; then at matched bandwidth
# (clf_qp_matched, pid_matched: same natural frequency and damping as RES-ISS-CLF-QP, `cdpr gains`)
# and RES-ISS-CLF-QP with the disturbance observer. The report shows both comparisons side by side.
# Then the reference run under realistic sensing (encoders + winch tensions, pose by FK in the
# state_estimator) and realistic_tracker (+ motion-capture tracker): the report's "Sensing" section
# shows the estimator's error against the plant's truth and the detection per sensing mode.
# Output: runs/<UTC timestamp>/<run>/{bag/,config.yaml,metrics.json,params/,logs/} and
#         runs/<UTC timestamp>/report/{report.html,metrics.md,metrics.csv,*.png}
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
"$root/scripts/setup.sh"
# shellcheck disable=SC1091
. "$root/scripts/env.sh"
cd "$root"
stamp="$(date -u +%Y%m%dT%H%M%SZ)"
base="runs/$stamp"
mkdir -p "$base"
runs=(
  "reference res_iss_clf_qp on"
  "reference res_iss_clf_qp off"
  "reference clf_qp on"
  "reference pid on"
  "reference pid off"
  "withdraw res_iss_clf_qp on"
  "reference clf_qp_matched on"
  "reference pid_matched on"
  "reference res_iss_clf_qp_do on"
  "reference res_iss_clf_qp on realistic"
  "reference res_iss_clf_qp on realistic_tracker"
)
for spec in "${runs[@]}"; do
  read -r scenario controller management sensing <<<"$spec"
  sensing="${sensing:-ideal}"
  name="${scenario}_${controller}_$([ "$management" = on ] && echo managed || echo unmanaged)"
  [ "$sensing" = ideal ] || name="${name}_${sensing}"
  echo "== $name"
  python -m cdpr_bringup run "$scenario" --controller "$controller" --management "$management" \
    --sensing "$sensing" --mode lockstep --out "$base/$name"
done
python -m cdpr_bringup report "$base"/*/ --out "$base/report"
python -m cdpr_bringup gains > "$base/report/gains.txt"
echo
cat "$base/report/metrics.md"
echo
echo "HTML report: $root/$base/report/report.html"
