#!/usr/bin/env bash
# The "touch matters" protocol of issue #8 with each run alone on the machine: obs=full first, then
# obs=no_force, each with two collector workers beside its learner (collector.num_collectors=2), so one
# run uses both cores of a 2-core machine instead of sharing them with its pair.
#   DECISIONS=250000 bash scripts/touch_solo.sh <name> <seed> <max minutes per run> [extra train overrides...]
# Everything else is scripts/touch_pair.sh's (results/touch/<name>_*, training logs, the 100-geometry
# evaluations); the budget and the seed are the same for both runs. Run it in the background:
#   (setsid nohup env DECISIONS=250000 bash scripts/touch_solo.sh solo2_s0 0 60 loss.loss=l2 > solo.log 2>&1 &)
set -euo pipefail
cd "$(dirname "$0")/.."
[ "$#" -ge 3 ] || { echo "usage: [DECISIONS=n] bash scripts/touch_solo.sh <name> <seed> <max minutes> [overrides...]" >&2; exit 2; }
name="$1"; seed="$2"; minutes="$3"; shift 3
for obs in full no_force; do
  OBS="$obs" bash scripts/touch_pair.sh "$name" "$seed" "$minutes" collector.num_collectors=2 "$@"
done
