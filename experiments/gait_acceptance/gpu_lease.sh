#!/usr/bin/env bash
# One GPU lease's work, meant to run in the background (`setsid nohup bash ... &`) so that it outlives the call that
# starts it and the 10-minute limit of a call. In order, each step skipped once done:
#   1. the rollout-graph check on the GPU: tests/test_rollout.py's graph == eager test, then
#      `bench train --rollout eager,graph` (ROOT/rollout_test.log, ROOT/bench_rollout.json); the same for the
#      differentiable rollout's graphs: tests/test_diff.py's replay test and `bench learnable`
#      (ROOT/learnable_test.log, ROOT/bench_learnable.json);
#   2. the gait acceptance run (run.sh, to the end) with train.rollout=graph if that test passed, else eager;
#   3. the packing benchmark (ROOT/packed.json), a prior=learnable torque stage from the same position policy
#      (ROOT/learnable, with the differentiable rollout's graphs if their test passed) and the speed issue's stage
#      table (ROOT/stages.json).
# Everything appends to ROOT/lease.log; poll it from later calls (`tail ROOT/lease.log`) and copy ROOT back each
# time, since a machine can be taken back at any moment (then carry ROOT to the next machine and start this again).
#
#   setsid nohup bash experiments/gait_acceptance/gpu_lease.sh [ROOT (default runs/go1_acceptance)] &
set -u
root=${1:-runs/go1_acceptance}
NAME=lease
source "$(dirname "$0")/budget.sh"
mkdir -p "$root"
exec >>"$root/lease.log" 2>&1
echo "lease: start $(date -u +%FT%TZ) on $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)"
# gpu_check NAME TEST_FILE TEST_NAME BENCH_ARGS...: a GPU-only test (ROOT/NAME_test.log; ROOT/NAME_ok once it
# passed), then `python -m decap_diff.bench BENCH_ARGS` (ROOT/bench_NAME.json); skipped once its test log exists
gpu_check() {
  local name=$1 file=$2 test=$3; shift 3
  [ -f "$root/${name}_test.log" ] && return
  timeout 300 python -m pytest "$file" -q -x -k "$test" -p no:cacheprovider >"$root/${name}_test.log" 2>&1 \
    && touch "$root/${name}_ok"
  echo "lease: $name graph test $([ -f "$root/${name}_ok" ] && echo passed || echo failed) $(date -u +%T)"
  timeout 240 python -m decap_diff.bench "$@" --json "$root/bench_${name}.json" >"$root/bench_${name}.log" 2>&1
  echo "lease: bench $* rc=$? $(date -u +%T)"
}
gpu_check rollout tests/test_rollout.py graph_rollout_matches_eager train --device cuda --worlds 4096 --steps 20 \
  --rollout eager,graph
gpu_check learnable tests/test_diff.py graph_replay_equals_eager learnable --device cuda --worlds 4096 --steps 10
mode=eager
[ -f "$root/rollout_ok" ] && mode=graph
echo "lease: acceptance with train.rollout=$mode"
bash "$(dirname "$0")/run.sh" "$root" train.rollout=$mode || { echo "lease: acceptance stopped"; exit 1; }
[ -f "$root/packed.json" ] || python -m decap_diff.bench packed --runs 4 --root "$root/packed" \
  --json "$root/packed.json" -- robot=go1 stage=torque position_policy="$root/main/position/checkpoint.pt" \
  imitation="$root/main/imitation.npz" train.iterations=200 train.quality=false train.eval_steps=0 \
  train.rollout=$mode || echo "lease: packed benchmark failed"
learnable_graph=false
[ -f "$root/learnable_ok" ] && learnable_graph=true
finished "$root/learnable" || run python -m decap_diff.train robot=go1 stage=torque prior=learnable \
  imitation="$root/main/imitation.npz" position_policy="$root/main/position/checkpoint.pt" \
  train.learnable.graph=$learnable_graph train.rollout=$mode "$(resume "$root/learnable")" \
  hydra.run.dir="$root/learnable" || { echo "lease: learnable stage stopped"; exit 1; }
python benchmarks/stages.py --main "$root/main" --learnable "$root/learnable" --packed "$root/packed.json" \
  --json "$root/stages.json"
echo "lease: done $(date -u +%FT%TZ)"
