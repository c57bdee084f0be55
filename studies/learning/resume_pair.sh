#!/usr/bin/env bash
# Does a resumed run follow the unbroken run's curve? Two runs of the default recipe side by side (one
# core each), the same seed and budget: "unbroken" trains <minutes>; "resumed" stops at half of it (its
# budget ends there: a final checkpoint with the replay), then continues with the same command plus
# resume= to the full budget. Both keep a checkpoint every 15 minutes, evaluated greedily on the first 100
# geometries of cases 2 and 3 (studies/learning/checkpoint_curve.py) into results/learning/resume/.
#
#   bash studies/learning/resume_pair.sh <seed> <minutes> ["<overrides for both>"]
#   bash studies/learning/resume_pair.sh 0 60
#
# CODE=<dir> trains with another checkout's code (a frozen worktree) while this one is edited.
set -euo pipefail
cd "$(dirname "$0")/../.."
[ "$#" -ge 2 ] || { echo "usage: resume_pair.sh <seed> <minutes> [overrides]" >&2; exit 2; }
seed="$1"; minutes="$2"; extra="${3:-}"
half=$(python3 -c "print($minutes / 2)")
source studies/learning/_common.sh  # repo, code, py, the environment, CPU priority, train_arm, curve_arm
mkdir -p outputs/learning/resume results/learning/resume

train() {  # <run dir> <max minutes> [more overrides]
  local out="$1" budget="$2"; shift 2
  mkdir -p "$out"
  # shellcheck disable=SC2086  # the overrides are words
  (cd "$code" && "$py" -m velcro_rl.train seed="$seed" logger=csv train.progress=false \
    train.total_frames=100000000 train.max_minutes="$budget" checkpoint.every_frames=0 \
    checkpoint.every_minutes=15 checkpoint.keep=20 checkpoint.save_replay=true \
    run_dir="$out" hydra.run.dir="$out/hydra" $extra "$@") >> "$out/train.log" 2>&1
}

unbroken="$repo/outputs/learning/resume/unbroken_s$seed"
resumed="$repo/outputs/learning/resume/resumed_s$seed"
train "$unbroken" "$minutes" & pid_a=$!
( train "$resumed" "$half" && train "$resumed" "$minutes" resume="$resumed" ) & pid_b=$!
wait "$pid_a" || echo "the unbroken run ended with an error: see $unbroken/train.log" >&2
wait "$pid_b" || echo "the resumed run ended with an error: see $resumed/train.log" >&2

for arm in unbroken resumed; do
  "$py" studies/learning/checkpoint_curve.py "outputs/learning/resume/${arm}_s$seed" --label "${arm}_s$seed" \
    --out "results/learning/resume/${arm}_s$seed.json" > "outputs/learning/resume/${arm}_s$seed/curve.log" 2>&1 &
done
wait
tail -n 1 outputs/learning/resume/*_s"$seed"/curve.log
