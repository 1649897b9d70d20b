#!/usr/bin/env bash
# The gait acceptance run (issue "A Go1 gait worth deploying"): `python -m decap_diff.train robot=go1` defaults at
# paper scale on one GPU, then imitation only (`prior=none`) and DecAP on the authors' reference CSV, both torque
# stages from the same position policy. Every step resumes: run it again with the same ROOT until it prints
# "acceptance: done". BUDGET_S (seconds) ends it early (exit 3) so that a GPU call of limited length stops inside a
# stage, which the next call resumes.
#
#   BUDGET_S=560 bash experiments/gait_acceptance/run.sh [ROOT (default runs/go1_acceptance)] [extra overrides...]
#
# The torque stages run one after another: side by side on one H200 they gained no throughput (140-142 k policy
# steps/s each, 421 k together, against 401-415 k alone; 2026-12-16, rsl update). `python -m decap_diff.bench
# packed` measures packing as it stands.
set -uo pipefail
root=${1:-runs/go1_acceptance}; shift || true
NAME=acceptance
source "$(dirname "$0")/budget.sh"
train=(python -m decap_diff.train robot=go1 "$@")
main=$root/main
csv=assets/reference/decap_go1/imitation_data_go1_and_go2.csv
mkdir -p "$root"
finished "$main" || run "${train[@]}" stage=all "$(resume "$main")" hydra.run.dir="$main"
from_main=(position_policy="$main/position/checkpoint.pt")
finished "$root/none" || run "${train[@]}" stage=torque prior=none imitation="$main/imitation.npz" "${from_main[@]}" \
  "$(resume "$root/none")" hydra.run.dir="$root/none"
finished "$root/csv" || run "${train[@]}" stage=torque imitation="$csv" "${from_main[@]}" "$(resume "$root/csv")" \
  hydra.run.dir="$root/csv"
echo "acceptance: done"
