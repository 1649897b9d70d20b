# Sourced by the resumable GPU scripts here: `run CMD...` runs a command under what is left of BUDGET_S (seconds)
# and ends the script with exit 3 when the budget is spent or the command stops, so that a GPU call of limited
# length stops inside a stage, which the next call resumes. NAME (the script's) prefixes the messages.
deadline=$(( $(date +%s) + ${BUDGET_S:-1000000} ))
# resume=true once a run directory exists (train refuses it for a directory without a run)
resume() { [ -f "$1/config.yaml" ] && echo resume=true || echo resume=false; }
# a run whose summary has its quality cards has finished
finished() { python -c "import json,sys; sys.exit('quality' not in json.load(open(sys.argv[1])))" "$1/summary.json" \
             2>/dev/null; }
run() {
  local left=$(( deadline - $(date +%s) ))
  [ "$left" -gt 30 ] || { echo "$NAME: budget spent"; exit 3; }
  timeout "$left" "$@" || { echo "$NAME: stopped ($*)"; exit 3; }
}
