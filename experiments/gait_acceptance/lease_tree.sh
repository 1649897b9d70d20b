#!/usr/bin/env bash
# The working tree a GPU call carries, made small enough for its 64 MiB (tree and carried files together): the
# committed run results (experiments/results, about 32 MB) leave the index and are ignored while a lease runs, and
# come back after it. The files stay on disk and in HEAD; only the index changes.
#
#   bash experiments/gait_acceptance/lease_tree.sh slim      # before the first GPU call
#   bash experiments/gait_acceptance/lease_tree.sh restore   # after the last, before any plain `git commit`
#
# While slimmed, `git status` shows the results as deleted: commit only named paths (`git commit -- PATHS`), never
# `git commit -a`, which would delete them from main.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
results=experiments/results
exclude=.git/info/exclude
mkdir -p .git/info && touch "$exclude"
grep -qx "/.whl/" "$exclude" || echo "/.whl/" >>"$exclude"  # the wheelhouse is carried, never tracked
case "${1:-}" in
  slim)
    grep -qx "/$results/" "$exclude" && { echo "lease_tree: already slim"; exit 0; }
    git rm -r -q --cached "$results"
    echo "/$results/" >>"$exclude"
    echo "lease_tree: slim; the call carries $(git ls-files -z | du -cb --files0-from=- | tail -1 | cut -f1) bytes" \
      "of tracked files"
    ;;
  restore)
    git reset -q -- "$results"
    sed -i "\#^/$results/\$#d" "$exclude"
    tracked=$(git ls-files "$results" | wc -l)
    expected=$(git ls-tree -r --name-only HEAD "$results" | wc -l)
    [ "$tracked" -eq "$expected" ] || { echo "lease_tree: $tracked of $expected result files tracked" >&2; exit 1; }
    echo "lease_tree: restored ($tracked result files tracked)"
    ;;
  *) echo "usage: lease_tree.sh slim|restore" >&2; exit 2 ;;
esac
