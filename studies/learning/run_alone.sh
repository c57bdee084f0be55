#!/usr/bin/env bash
# One arm of the learning-efficiency study alone, under a pair's conditions: the same command as an arm
# of run_pair.sh (env=train, one collector worker beside the learner, a checkpoint every 15 minutes), the
# whole run pinned to one CPU, as each arm of a pair has about one core. Its curve is then compared with
# an arm of the same seed that ran in a pair before or after it ("alternated on the same host"), and the
# other core stays free for light work. Then every checkpoint is evaluated greedily on the first 100
# geometries of test cases 2 and 3 into results/learning/<arm>_s<seed>.json.
#
#   bash studies/learning/run_alone.sh <seed> <minutes> <arm> "<overrides>"
#   CPU=1 bash studies/learning/run_alone.sh 1 60 rescale "loss.value_rescale=true optim.max_grad_norm=1000"
#
# CPU=<n> picks the core (default 1). CODE=<dir> trains with the code of another checkout.
set -euo pipefail
cd "$(dirname "$0")/../.."
[ "$#" -eq 4 ] || { echo "usage: run_alone.sh <seed> <minutes> <arm> <overrides>" >&2; exit 2; }
seed="$1"; minutes="$2"; arm="$3"; overrides="$4"
repo="$(pwd)"
code="${CODE:-$repo}"
cpu="${CPU:-1}"
py="$repo/.venv/bin/python"
export MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=offline
# Autogroup: priority over other work on the host, as run_pair.sh does (a no-op unless root).
{ echo -15 > /proc/self/autogroup; } 2>/dev/null || true
out="$repo/outputs/learning/${arm}_s$seed"
mkdir -p "$out" results/learning
# shellcheck disable=SC2086  # the overrides are words
(cd "$code" && taskset -c "$cpu" "$py" -m velcro_rl.train env=train seed="$seed" logger=csv train.progress=false \
  train.total_frames=100000000 train.max_minutes="$minutes" checkpoint.every_frames=0 \
  checkpoint.every_minutes=15 checkpoint.keep=20 checkpoint.save_replay=false \
  run_dir="$out" hydra.run.dir="$out/hydra" $overrides) > "$out/train.log" 2>&1 \
  || echo "arm $arm ended with an error: see $out/train.log" >&2
"$py" studies/learning/checkpoint_curve.py "$out" --label "${arm}_s$seed" \
  --out "results/learning/${arm}_s$seed.json" > "$out/curve.log" 2>&1
tail -n 1 "$out/curve.log"
