#!/usr/bin/env bash
# One recipe alone on the host (both cores: two collector workers beside the learner), as a user's main
# job would run: env=train, a checkpoint every 15 minutes (with its replay, so the run can be resumed),
# a 100-episode validation on the fixed validation geometries every 40,000 decisions (the best validated
# policy kept in <run>/best), then every checkpoint evaluated greedily on the first 100 geometries of
# cases 2 and 3 (studies/learning/checkpoint_curve.py) into results/learning/solo/<label>_s<seed>.json.
#
#   bash studies/learning/solo_run.sh <label> <seed> <minutes> ["<overrides>"]
#   bash studies/learning/solo_run.sh upb18 0 120 "train.updates_per_batch=18"
#
# Stop it early with Ctrl-C (or SIGINT to its process group): a final checkpoint is written, and the
# same command plus resume=outputs/learning/solo/<label>_s<seed> continues it (train.max_minutes counts
# the minutes already trained). CODE=<dir> trains with another checkout's code.
set -euo pipefail
cd "$(dirname "$0")/../.."
[ "$#" -ge 3 ] || { echo "usage: solo_run.sh <label> <seed> <minutes> [overrides]" >&2; exit 2; }
label="$1"; seed="$2"; minutes="$3"; extra="${4:-}"
source studies/learning/_common.sh  # repo, code, py, the environment, CPU priority, train_arm, curve_arm
out="$repo/outputs/learning/solo/${label}_s$seed"
mkdir -p "$out" results/learning/solo
# shellcheck disable=SC2086  # the overrides are words
(cd "$code" && "$py" -m velcro_rl.train env=train seed="$seed" logger=csv train.progress=false \
  train.total_frames=100000000 train.max_minutes="$minutes" checkpoint.every_frames=0 \
  checkpoint.every_minutes=15 checkpoint.keep=20 collector.num_collectors=2 eval.episodes=100 \
  eval.every_frames=40000 run_dir="$out" hydra.run.dir="$out/hydra" $extra) >> "$out/train.log" 2>&1 || true
"$py" studies/learning/checkpoint_curve.py "$out" --label "${label}_s$seed" --workers 2 \
  --out "results/learning/solo/${label}_s$seed.json" > "$out/curve.log" 2>&1
tail -n 1 "$out/curve.log"
