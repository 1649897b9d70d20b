#!/usr/bin/env bash
# The gait acceptance run (issue "A Go1 gait worth deploying"): `python -m decap_diff.train robot=go1` defaults at
# paper scale on one GPU, then imitation only (`prior=none`) and DecAP on the authors' reference CSV, both torque
# stages from the same position policy. Every step resumes, so the script can be re-run after a kill (a GPU call
# ends after 10 minutes): run it again with the same ROOT until it prints "acceptance: done".
#
#   bash experiments/gait_acceptance/run.sh [ROOT (default runs/go1_acceptance)] [extra overrides...]
#
# The three torque stages run side by side on the one GPU. Measured on one H200 (2026-12-16): 140-142 k policy
# steps/s each, 421 k together, against 401-415 k for one stage alone: no throughput gained over running them one
# after another (the GPU time-slices the processes), but one script, one resume, one kill point.
set -uo pipefail
root=${1:-runs/go1_acceptance}; shift || true
train=(python -m decap_diff.train robot=go1 "$@")
main=$root/main
csv=assets/reference/decap_go1/imitation_data_go1_and_go2.csv
mkdir -p "$root"
# resume=true once a run directory exists (train refuses it for a directory without a run): a stage with no
# checkpoint yet starts from its first iteration, a finished one is skipped (position, collect) or only re-evaluated
# and re-exported (torque), and summary.json keeps the earlier stages.
resume() { [ -f "$1/config.yaml" ] && echo resume=true || echo resume=false; }
"${train[@]}" stage=position "$(resume "$main")" hydra.run.dir="$main" || exit 1
"${train[@]}" stage=collect resume=true hydra.run.dir="$main" || exit 1
from_main=(position_policy="$main/position/checkpoint.pt")
"${train[@]}" stage=torque resume=true hydra.run.dir="$main" > "$root/torque_decap.log" 2>&1 &
"${train[@]}" stage=torque prior=none imitation="$main/imitation.npz" "${from_main[@]}" "$(resume "$root/none")" \
  hydra.run.dir="$root/none" > "$root/torque_none.log" 2>&1 &
"${train[@]}" stage=torque imitation="$csv" "${from_main[@]}" "$(resume "$root/csv")" hydra.run.dir="$root/csv" \
  > "$root/torque_csv.log" 2>&1 &
wait
tail -n 12 "$root"/torque_*.log
for run in main none csv; do
  python - "$root/$run/summary.json" <<'PY' || exit 1
import json, sys
s = json.load(open(sys.argv[1]))
assert "quality" in s and "torque" in s["stages"], f"{sys.argv[1]}: not finished"
PY
done
echo "acceptance: done"
