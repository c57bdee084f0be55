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
cpu="${CPU:-1}"
source studies/learning/_common.sh  # repo, code, py, the environment, CPU priority, train_arm, curve_arm
mkdir -p results/learning
train_arm "$arm" "$overrides" taskset -c "$cpu" \
  || echo "arm $arm ended with an error: see outputs/learning/${arm}_s$seed/train.log" >&2
curve_arm "$arm"
tail -n 1 "outputs/learning/${arm}_s$seed/curve.log"
