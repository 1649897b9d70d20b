#!/usr/bin/env bash
# The one command of every GPU call of a lease (device tool), the same each time:
#   1. installs the wheelhouse parts carried so far (.whl/install.sh); until all are here, that is all it does;
#   2. once they are, and on the first call that has them, unpacks the carried Warp cache (.whl/warpcache.tar), copies
#      FROM's position policy to /tmp/from and starts gpu_lease.sh in the background on /tmp/lease;
#   3. waits up to WAIT_S (540) seconds for the lease to end, then packs /tmp/lease into $OUT (below).
# What comes back: at most 8 files of at most 16 MiB from $OUT, no deeper than two folders (the device tool's
# limits; on 2026-12-24 a copied tree came back as its first eight files), so the lease comes back as archives,
# unpacked here with `tar xzf FILE`: $OUT/lease_logs.tgz (logs, JSON, configs, TensorBoard events: everything but
# networks and imitation data), $OUT/lease_policies.tgz (each run's policy.pt bundle, not those of the packing
# benchmark's runs; `python -m decap_diff.policies.export` makes the exports again), a lease_position_RUN.tgz per run
# with a position stage (its last checkpoint.pt and imitation.npz: what a later FROM= lease starts from), and
# $OUT/lease.log. Each archive is written on its own, so that one over the size limit costs only itself.
# Carry one part per call: p0 alone first, then p1, then p2 with .whl/warpcache.tar (and FROM's files); later calls
# carry nothing and only wait and copy. See gpu_lease.sh for what the lease runs.
#
#   [FROM=experiments/results/go1_h200_shaped/main] [CHECKS_ONLY=1] [AB="OVERRIDES"] [POSITION_AB="V0|V1|..."] \
#     bash experiments/gait_acceptance/gpu_call.sh SHA
set -u
commit=${1:?the commit the tree is at (DECAP_DIFF_COMMIT)}
root=/tmp/lease
bash .whl/install.sh || exit 1
[ -f /tmp/site/.complete ] || exit 0
# Warp's CPU compiler, left out of the wheelhouse, in case a run needs CPU kernels: carry .whl/warp-clang.so.xz
# (xz -c warp/bin/warp-clang.so of the same Warp wheel)
[ -f .whl/warp-clang.so.xz ] && [ ! -f /tmp/site/warp/bin/warp-clang.so ] \
  && xz -dc .whl/warp-clang.so.xz >/tmp/site/warp/bin/warp-clang.so
if [ ! -f "$root/.started" ]; then
  [ -d /tmp/warpcache ] || { tar xf .whl/warpcache.tar -C /tmp && cp /tmp/warpcache/sitecustomize.py /tmp/site/; } \
    || echo "gpu_call: no Warp cache; modules compile on first use"
  from=
  if [ -n "${FROM:-}" ]; then
    mkdir -p /tmp/from && cp "$FROM/position_checkpoint.pt" "$FROM/imitation.npz" /tmp/from/ && from=/tmp/from
  fi
  mkdir -p "$root" && touch "$root/.started"
  export PYTHONPATH=/tmp/site:$PWD WARP_CACHE_PATH=/tmp/warpcache DECAP_WARP_CUBIN=1 DECAP_DIFF_COMMIT=$commit \
    PYTHONUNBUFFERED=1
  FROM=$from setsid nohup bash experiments/gait_acceptance/gpu_lease.sh "$root" >"$root/nohup.log" 2>&1 </dev/null &
fi
end=$((SECONDS + ${WAIT_S:-540}))
while [ "$SECONDS" -lt "$end" ] && ! grep -q "lease: done\|stopped" "$root/lease.log" 2>/dev/null; do sleep 10; done
parent=$(dirname "$root") name=$(basename "$root")
tar czf "$OUT/lease_logs.tgz" -C "$parent" --exclude='*.pt' --exclude='*.pt2' --exclude='*.onnx' \
  --exclude='imitation.npz' "$name"
(cd "$parent" && find "$name" -name policy.pt ! -path "$name/packed/*" -print0 \
  | tar czf "$OUT/lease_policies.tgz" --null -T -)
for checkpoint in "$root"/*/position/checkpoint.pt; do
  [ -f "$checkpoint" ] || continue
  run=$(basename "$(dirname "$(dirname "$checkpoint")")")
  (cd "$parent" && tar czf "$OUT/lease_position_$run.tgz" "$name/$run/position/checkpoint.pt" \
    $([ -f "$root/$run/imitation.npz" ] && echo "$name/$run/imitation.npz"))
done
cp "$root/lease.log" "$OUT/" 2>/dev/null
tail -n 40 "$root/lease.log"
