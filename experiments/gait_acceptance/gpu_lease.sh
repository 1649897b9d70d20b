#!/usr/bin/env bash
# One GPU lease's work, meant to run in the background (`setsid nohup bash ... &`) so that it outlives the call that
# starts it and the 10-minute limit of a call: the gait acceptance run (run.sh, to the end), then the packing
# benchmark and the speed issue's stage table. Everything appends to ROOT/lease.log; poll it from later calls
# (`tail ROOT/lease.log`) and copy ROOT back each time, since a machine can be taken back at any moment.
#
#   setsid nohup bash experiments/gait_acceptance/gpu_lease.sh [ROOT (default runs/go1_acceptance)] &
set -u
root=${1:-runs/go1_acceptance}
mkdir -p "$root"
exec >>"$root/lease.log" 2>&1
echo "lease: start $(date -u +%FT%TZ) on $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)"
bash "$(dirname "$0")/run.sh" "$root" || { echo "lease: acceptance stopped"; exit 1; }
python -m decap_diff.bench packed --runs 4 --root "$root/packed" --json "$root/packed.json" -- robot=go1 \
  stage=torque position_policy="$root/main/position/checkpoint.pt" imitation="$root/main/imitation.npz" \
  train.iterations=200 train.quality=false train.eval_steps=0 || echo "lease: packed benchmark failed"
python benchmarks/stages.py --main "$root/main" --packed "$root/packed.json" --json "$root/stages.json"
echo "lease: done $(date -u +%FT%TZ)"
