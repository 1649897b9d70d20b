#!/usr/bin/env bash
# One GPU lease's work, meant to run in the background (`setsid nohup bash ... &`) so that it outlives the call that
# starts it and the 10-minute limit of a call. In order, each step skipped once done:
#   1. `python -m decap_diff.train robot=go1` at its defaults (ROOT/main), the gait issue's acceptance run, with
#      train.rollout=graph if an earlier lease's rollout-graph test passed in ROOT, else eager;
#   2. the rollout-graph check on the GPU: tests/test_rollout.py's graph == eager test, then
#      `bench train --rollout eager,graph` (ROOT/rollout_test.log, ROOT/bench_rollout.json); the same for the
#      differentiable rollout's graphs: tests/test_diff.py's replay test and `bench learnable`
#      (ROOT/learnable_test.log, ROOT/bench_learnable.json); and `bench env` (ROOT/bench_env.json);
#   3. a prior=learnable torque stage from the main run's position policy (ROOT/learnable, with the differentiable
#      rollout's graphs if their test passed) and the speed issue's stage table (ROOT/stages.json);
#   4. the rest of the gait acceptance run (run.sh: prior=none and the authors' CSV), the packing benchmark
#      (ROOT/packed.json) and the stage table again with it.
# Scarce GPU time goes to what the open issues need first: the default run (the gait), the graph checks (speed), the
# learnable stage. With FROM=DIR (a committed run's position_checkpoint.pt and imitation.npz) step 1 is skipped and
# step 3 is instead an exponential and a learnable torque stage from that position policy (ROOT/exponential,
# ROOT/learnable) and ROOT/diff.json (benchmarks/diff_stages.py), and the lease ends there;
# with CHECKS_ONLY=1 it is step 2 alone. With AB="OVERRIDES" (training overrides, e.g.
# AB="env.position_rewards.feet_clearance_l2=-50") step 1 is skipped and, after step 2, one run of the defaults with
# those overrides (ROOT/ab: position, collection, torque stage, quality cards) ends the lease, an A/B against a
# committed default run (experiments/results/go1_h100_default). With POSITION_AB="OVERRIDES|OVERRIDES|..." step 1 is
# skipped and, after the rollout-graph check, position stages alone, one per variant (ROOT/pos_N, N in the order
# given; ROOT/position_variants.txt), each ending with its position policy's quality card (summary.json["quality"]):
# the gait shaping's A/B at a third of a whole run's cost. The best variant that meets the card's thresholds
# (pick_variant.py) then goes on to its collection and torque stage; the rest of step 2 follows. E.g.
#   POSITION_AB="env.position_rewards.feet_air_time_variance=-10|+env.position_rewards.feet_half_contact=0.25"
# Everything appends to ROOT/lease.log; poll it from later calls (`tail ROOT/lease.log`) and copy ROOT back each
# time, since a machine can be taken back at any moment (then carry ROOT to the next machine and start this again).
#
#   setsid nohup bash experiments/gait_acceptance/gpu_lease.sh [ROOT (default runs/go1_acceptance)] &
#
# Prepared on the CPU machine beforehand: `python experiments/gait_acceptance/gpu_wheelhouse.py` (.whl/p0..p2, the
# installed versions, three transfers) and `python experiments/gait_acceptance/warp_cache.py` (.whl/warpcache.tar,
# sm_90 CUBINs of the modules the tests and stages load). gpu_call.sh is the command of each GPU call: it installs
# the parts, unpacks the cache and starts this script in the background on /tmp/lease.
#
# Before a lease, dry-run it on the CPU, so that a script or command line that drifted fails here and not on scarce
# GPU time: LEASE_TINY (training overrides) is added to every training command and the benchmarks run at CPU sizes
# (the GPU-only tests skip, and a skipped test counts as not passed). With FROM, or CHECKS_ONLY=1, as on the GPU:
#   LEASE_TINY="sim.device=cpu sim.world_count=2 train.iterations=2 train.collect.steps=20" \
#     bash experiments/gait_acceptance/gpu_lease.sh /tmp/dry; tail /tmp/dry/lease.log
set -u
root=${1:-runs/go1_acceptance}
NAME=lease
source "$(dirname "$0")/budget.sh"
read -r -a tiny <<<"${LEASE_TINY:-}"
# bench_size WORLDS STEPS: the benchmark's device and size (on the CPU with LEASE_TINY)
bench_size() { if [ -n "${LEASE_TINY:-}" ]; then echo --device cpu --worlds 2 --steps 2; else
               echo --device cuda --worlds "$1" --steps "$2"; fi; }
mkdir -p "$root"
exec >>"$root/lease.log" 2>&1
echo "lease: start $(date -u +%FT%TZ) on $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)" \
  "${LEASE_TINY:+(dry run: $LEASE_TINY)}"
# gpu_check NAME TEST_FILE TEST_NAME BENCH_ARGS...: a GPU-only test, in this process (`-o addopts=`: no xdist
# workers; the wheelhouse has no pytest-xdist) (ROOT/NAME_test.log; ROOT/NAME_ok once it passed: skipped is
# not passed), then `python -m decap_diff.bench BENCH_ARGS` (ROOT/bench_NAME.json); skipped once its test log exists
gpu_check() {
  local name=$1 file=$2 test=$3; shift 3
  [ -f "$root/${name}_test.log" ] && return
  timeout 300 python -m pytest "$file" -q -x -k "$test" -p no:cacheprovider -o addopts= \
    >"$root/${name}_test.log" 2>&1 && grep -q "[0-9] passed" "$root/${name}_test.log" && touch "$root/${name}_ok"
  echo "lease: $name graph test $([ -f "$root/${name}_ok" ] && echo passed || echo "not passed") $(date -u +%T)"
  timeout 240 python -m decap_diff.bench "$@" --json "$root/bench_${name}.json" >"$root/bench_${name}.log" 2>&1
  echo "lease: bench $* rc=$? $(date -u +%T)"
}
# the training rollout: CUDA graphs once this ROOT's rollout-graph test passed, else eager
rollout_mode() { [ -f "$root/rollout_ok" ] && echo graph || echo eager; }
main=$root/main
if [ -z "${FROM:-}${CHECKS_ONLY:-}${AB:-}${POSITION_AB:-}" ] && ! finished "$main"; then
  mode=$(rollout_mode)
  echo "lease: the default run, train.rollout=$mode"
  run python -m decap_diff.train robot=go1 train.rollout=$mode "${tiny[@]}" "$(resume "$main")" \
    hydra.run.dir="$main" || { echo "lease: default run stopped"; exit 1; }
  echo "lease: default run done $(date -u +%T)"
fi
gpu_check rollout tests/test_rollout.py graph_rollout_matches_eager train $(bench_size 4096 20) --rollout eager,graph
later_checks() {
  # 6 updates a path (bench learnable writes each path's figures as it goes, so a cut-short run keeps them)
  gpu_check learnable tests/test_diff.py graph_replay_equals_eager learnable $(bench_size 4096 6)
  # the env step against raw physics (the benchmarks README's open re-measurement after d4434ab)
  [ -f "$root/bench_env.json" ] || { timeout 180 python -m decap_diff.bench env $(bench_size 4096 200) \
    --json "$root/bench_env.json" >"$root/bench_env.log" 2>&1; echo "lease: bench env rc=$? $(date -u +%T)"; }
}
[ -n "${POSITION_AB:-}" ] || later_checks  # a position A/B runs them after its variants: the gait comes first
[ -n "${CHECKS_ONLY:-}" ] && { echo "lease: done (checks only) $(date -u +%FT%TZ)"; exit 0; }
mode=$(rollout_mode)
if [ -n "${POSITION_AB:-}" ]; then
  # position stages alone, one per variant (each with its policy's quality card in ROOT/pos_N/summary.json)
  IFS='|' read -r -a variants <<<"$POSITION_AB"
  [ -f "$root/position_variants.txt" ] || for n in "${!variants[@]}"; do echo "$n ${variants[$n]}"; done \
    >"$root/position_variants.txt"
  for n in "${!variants[@]}"; do
    read -r -a overrides <<<"${variants[$n]}"
    echo "lease: position variant $n (${variants[$n]}), train.rollout=$mode"
    finished "$root/pos_$n" || run python -m decap_diff.train robot=go1 stage=position "${overrides[@]}" \
      train.rollout=$mode "${tiny[@]}" "$(resume "$root/pos_$n")" hydra.run.dir="$root/pos_$n" \
      || { echo "lease: position variant $n stopped"; exit 1; }
  done
  # the variant that meets the card's thresholds with the highest lowest foot goes on to its collection and torque
  # stage in the same folder (ROOT/position_ab.json: every variant's card and verdict); PICK=N forces one (dry runs)
  best=${PICK:-$(python "$(dirname "$0")/pick_variant.py" "$root")}
  if [ -n "$best" ]; then
    read -r -a overrides <<<"${variants[$best]}"
    echo "lease: variant $best (${variants[$best]}): collection and torque stage"
    python -c "import json, sys; sys.exit('torque' not in json.load(open(sys.argv[1]))['stages'])" \
      "$root/pos_$best/summary.json" 2>/dev/null \
      || run python -m decap_diff.train robot=go1 "${overrides[@]}" train.rollout=$mode "${tiny[@]}" resume=true \
        hydra.run.dir="$root/pos_$best" || { echo "lease: variant $best's torque stage stopped"; exit 1; }
  else
    echo "lease: no position variant meets the thresholds"
  fi
  later_checks
  echo "lease: done (position A/B) $(date -u +%FT%TZ)"
  exit 0
fi
if [ -n "${AB:-}" ]; then
  read -r -a ab <<<"$AB"
  echo "lease: the A/B run ($AB), train.rollout=$mode"
  finished "$root/ab" || run python -m decap_diff.train robot=go1 "${ab[@]}" train.rollout=$mode "${tiny[@]}" \
    "$(resume "$root/ab")" hydra.run.dir="$root/ab" || { echo "lease: A/B run stopped"; exit 1; }
  echo "lease: done (A/B) $(date -u +%FT%TZ)"
  exit 0
fi
learnable_graph=false
[ -f "$root/learnable_ok" ] && learnable_graph=true
# the tile path once this lease's `bench learnable` found it faster than eager with the same dL/dw
learnable_tile=false
python -c "import json, sys; d = json.load(open(sys.argv[1]))['learnable']
sys.exit(not (d['tile']['update_s'] < d['eager']['update_s'] and d['tile']['max_rel_grad_diff'] < 1e-3))" \
  "$root/bench_learnable.json" 2>/dev/null && learnable_tile=true
echo "lease: train.rollout=$mode, train.learnable.graph=$learnable_graph," \
  "train.learnable.tile_gemm=$learnable_tile"
# torque_stage DIR PRIOR POSITION_CHECKPOINT IMITATION: a torque stage from a trained position policy (resumed)
torque_stage() {
  finished "$1" || run python -m decap_diff.train robot=go1 stage=torque prior="$2" position_policy="$3" \
    imitation="$4" train.learnable.graph=$learnable_graph train.learnable.tile_gemm=$learnable_tile \
    train.rollout=$mode "${tiny[@]}" "$(resume "$1")" \
    hydra.run.dir="$1" \
    || { echo "lease: $2 stage stopped"; exit 1; }
}
# diff_record EXPONENTIAL_RUN: issue 17's speed record (ROOT/diff.json) against ROOT/learnable
diff_record() {
  python benchmarks/diff_stages.py --exponential "$1" --learnable "$root/learnable" \
    --bench "$root/bench_learnable.json" --json "$root/diff.json" || echo "lease: no diff record"
}
if [ -n "${FROM:-}" ]; then
  # A short lease: FROM holds a committed position stage (position_checkpoint.pt, imitation.npz); an exponential
  # and a learnable torque stage from it, one after the other, give the differentiable rollout's stage ratio.
  for prior in exponential learnable; do
    torque_stage "$root/$prior" $prior "$FROM/position_checkpoint.pt" "$FROM/imitation.npz"
  done
  diff_record "$root/exponential"
  echo "lease: done (short) $(date -u +%FT%TZ)"
  exit 0
fi
torque_stage "$root/learnable" learnable "$main/position/checkpoint.pt" "$main/imitation.npz"
diff_record "$main"
stage_table() { python benchmarks/stages.py --main "$main" --learnable "$root/learnable" "$@" --json "$root/stages.json"; }
stage_table
bash "$(dirname "$0")/run.sh" "$root" train.rollout=$mode "${tiny[@]}" || { echo "lease: acceptance stopped"; exit 1; }
[ -f "$root/packed.json" ] || python -m decap_diff.bench packed --runs 4 --root "$root/packed" \
  --json "$root/packed.json" -- robot=go1 stage=torque position_policy="$main/position/checkpoint.pt" \
  imitation="$main/imitation.npz" train.iterations=200 train.quality=false train.eval_steps=0 \
  train.rollout=$mode "${tiny[@]}" || echo "lease: packed benchmark failed"
[ -f "$root/packed.json" ] && stage_table --packed "$root/packed.json"
echo "lease: done $(date -u +%FT%TZ)"
