#!/usr/bin/env bash
# Follow-up of the gait acceptance run: DecAP torque stages on references whose commands switch every 5 s
# (train.collect.switch_s=5), from the committed position policy, once plain and once with randomization=robust.
# Resumable: re-run with the same ROOT until it prints "switch_robust: done"; BUDGET_S (seconds) ends it early
# (exit 3) so that a GPU call of limited length stops between or inside stages, which resume.
#
#   BUDGET_S=560 bash experiments/gait_acceptance/switch_robust.sh [ROOT (runs/go1_switch)] [extra overrides...]
set -uo pipefail
root=${1:-runs/go1_switch}; shift || true
position=${POSITION:-experiments/results/go1_h200_shaped/main/position_checkpoint.pt}
NAME=switch_robust
source "$(dirname "$0")/budget.sh"
train=(python -m decap_diff.train robot=go1 position_policy="$position" train.collect.switch_s=5 "$@")
mkdir -p "$root"
if ! finished "$root/switch"; then
  run "${train[@]}" stage=collect "$(resume "$root/switch")" hydra.run.dir="$root/switch"
  run "${train[@]}" stage=torque randomization=none resume=true hydra.run.dir="$root/switch"  # plain (go1 now defaults to robust)
fi
if ! finished "$root/robust"; then
  run "${train[@]}" stage=torque randomization=robust imitation="$root/switch/imitation.npz" \
    "$(resume "$root/robust")" hydra.run.dir="$root/robust"
fi
echo "switch_robust: done"
