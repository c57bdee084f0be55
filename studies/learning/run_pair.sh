#!/usr/bin/env bash
# The learning-efficiency study's unit: two arms trained side by side (one core each) on the paper's
# protocol (env=train), the same seed and wall-clock budget, a checkpoint every 15 minutes; then every
# checkpoint of both evaluated greedily on the first 100 geometries of test cases 2 and 3
# (studies/learning/checkpoint_curve.py) into results/learning/<arm>_s<seed>.json.
#
#   bash studies/learning/run_pair.sh <seed> <minutes> <arm A> "<A's overrides>" <arm B> "<B's overrides>"
#   bash studies/learning/run_pair.sh 0 60 base "" upb18 "train.updates_per_batch=18"
#
# Runs go to outputs/learning/<arm>_s<seed>/ (logs, checkpoints: kept for resume and re-evaluation).
# CODE=<dir> trains with the code of another checkout (e.g. a git worktree frozen at a commit) while
# this one is edited. Start it in the background: setsid nohup bash studies/learning/run_pair.sh ... &
set -euo pipefail
cd "$(dirname "$0")/../.."
[ "$#" -eq 6 ] || { echo "usage: run_pair.sh <seed> <minutes> <arm A> <A overrides> <arm B> <B overrides>" >&2; exit 2; }
seed="$1"; minutes="$2"
source studies/learning/_common.sh  # repo, code, py, the environment, CPU priority, train_arm, curve_arm
mkdir -p outputs/learning results/learning

train_arm "$3" "$4" & pid_a=$!
train_arm "$5" "$6" & pid_b=$!
wait "$pid_a" || echo "arm $3 ended with an error: see outputs/learning/$3_s$seed/train.log" >&2
wait "$pid_b" || echo "arm $5 ended with an error: see outputs/learning/$5_s$seed/train.log" >&2

for arm in "$3" "$5"; do
  curve_arm "$arm" &
done
wait
tail -n 1 outputs/learning/*_s"$seed"/curve.log
