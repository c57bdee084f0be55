#!/usr/bin/env bash
# The "touch matters" protocol of issue #8 (README, "Learning: touch matters"), for one seed:
# trains the default multi-step agent with obs=full and obs=no_force on case 2, both at once (one
# core each), for the same wall-clock budget; then evaluates both greedily on the first 100 case-2
# test geometries and copies the small logs into results/touch/training_logs/.
#   bash scripts/touch_pair.sh <name> <seed> [minutes=40] [extra train overrides...]
# With DECISIONS=<n> in the environment the budget is n decisions per run instead (the same number of
# learner updates on any machine: updates follow decisions), and <minutes> is only a safety cap:
#   DECISIONS=150000 bash scripts/touch_pair.sh b150_s0 0 240
# With OBS=<obs> (e.g. OBS=full) only that observation set is trained and evaluated: two seeds of one
# set can then share the two cores (the pair's other half is run later, on the same budget).
# scripts/touch_solo.sh runs the two halves one after the other, each alone on the machine.
# Results: results/touch/<name>_soak_<obs>.json, results/touch/<name>_multistep_<obs>_case2.json.
# Run it in the background (it takes minutes + ~2): setsid nohup bash scripts/touch_pair.sh ... &
set -euo pipefail
cd "$(dirname "$0")/.."
name="$1"; seed="$2"; minutes="${3:-40}"; shift 3 || shift $#
PY=.venv/bin/python
decisions="${DECISIONS:-10000000}"
obs_sets="${OBS:-full no_force}"
mkdir -p outputs results/touch/training_logs
pids=()
for obs in $obs_sets; do
  "$PY" benchmarks/soak.py --minutes "$minutes" --frames 10000000 --run-dir "outputs/$name/$obs" \
    --out "results/touch/${name}_soak_${obs}.json" -- env=case2 obs="$obs" seed="$seed" \
    train.total_frames="$decisions" train.max_minutes="$minutes" "$@" > "outputs/${name}_${obs}_soak.log" 2>&1 &
  pids+=($!)
done
for pid in "${pids[@]}"; do
  wait "$pid" || { echo "a training run failed: see outputs/${name}_*_soak.log" >&2; exit 1; }
done
for obs in $obs_sets; do
  bash scripts/run.sh evaluate checkpoint="outputs/$name/$obs" case=2 episodes=100 workers=1 progress=false \
    output="results/touch/${name}_multistep_${obs}_case2.json" hydra.run.dir="outputs/${name}_eval_${obs}" &
done
wait
for obs in $obs_sets; do
  dest="results/touch/training_logs/${name}_${obs}"
  mkdir -p "$dest"
  cp -r "outputs/$name/$obs/logs" "outputs/$name/$obs/events.jsonl" "outputs/$name/$obs/summary.json" \
    "outputs/$name/$obs/config.yaml" "$dest/"  # a missing file means the run failed: stop here
done
"$PY" - "$name" "$obs_sets" <<'PY'
import json, sys
name = sys.argv[1]
for obs in sys.argv[2].split():
    d = json.load(open(f"results/touch/{name}_multistep_{obs}_case2.json"))
    print(obs, "eta", d["summary"]["eta"], "decisions", d["counters"]["frames"], "action_share",
          [round(x, 2) for x in d["summary"]["action_share"]])
PY
