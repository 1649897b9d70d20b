#!/usr/bin/env bash
# Issue 19 (Cassie and the Daisy hexapod at paper scale): `python -m decap_diff.train robot=ROBOT` defaults on one
# GPU (position + collect + DecAP torque stage, quality cards), then imitation only (`prior=none`) from the same
# position policy and imitation data. Every step resumes: run it again with the same ROOT until it prints
# "ROBOT: done". BUDGET_S (seconds) ends it early (exit 3) inside a stage, which the next call resumes.
#
#   BUDGET_S=560 bash experiments/gait_acceptance/robots.sh ROBOT [ROOT (default runs/ROBOT)] [extra overrides...]
#
# ROBOT: cassie_decap, daisy_decap or daisy. The Drake checks run on the CPU afterwards (benchmarks/README.md).
set -uo pipefail
robot=${1:?usage: robots.sh ROBOT [ROOT] [overrides...]}; shift
root=${1:-runs/$robot}; shift || true
NAME=$robot
source "$(dirname "$0")/budget.sh"
train=(python -m decap_diff.train robot="$robot" "$@")
main=$root/main
mkdir -p "$root"
finished "$main" || run "${train[@]}" stage=all "$(resume "$main")" hydra.run.dir="$main"
finished "$root/none" || run "${train[@]}" stage=torque prior=none imitation="$main/imitation.npz" \
  position_policy="$main/position/checkpoint.pt" "$(resume "$root/none")" hydra.run.dir="$root/none"
echo "$robot: done"
