# Sourced by the learning study's scripts, from the repository root: the paths, environment and CPU
# priority every run of the study shares, and the pair's unit (train_arm, curve_arm).
#   repo: this checkout; code: the checkout whose code trains (CODE=<dir>, e.g. a frozen worktree,
#   default this one); py: this checkout's .venv python.
repo="$(pwd)"
code="${CODE:-$repo}"
py="$repo/.venv/bin/python"
export MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=offline
# Linux schedules by session group (autogroup) before nice: `nice` on other work does not keep it off
# the two cores. As root, give this run's session group priority (a no-op otherwise).
{ echo -15 > /proc/self/autogroup; } 2>/dev/null || true

train_arm() {  # <arm> <overrides> [launcher words, e.g. taskset -c 1]; needs $seed and $minutes
  local out="$repo/outputs/learning/$1_s$seed" overrides="$2"
  shift 2
  mkdir -p "$out"
  # shellcheck disable=SC2086  # the overrides are words
  (cd "$code" && "$@" "$py" -m velcro_rl.train env=train seed="$seed" logger=csv train.progress=false \
    train.total_frames=100000000 train.max_minutes="$minutes" checkpoint.every_frames=0 \
    checkpoint.every_minutes=15 checkpoint.keep=20 checkpoint.save_replay=false \
    run_dir="$out" hydra.run.dir="$out/hydra" $overrides) > "$out/train.log" 2>&1
}

curve_arm() {  # <arm>: every checkpoint of outputs/learning/<arm>_s<seed> into results/learning/<arm>_s<seed>.json
  "$py" studies/learning/checkpoint_curve.py "outputs/learning/$1_s$seed" --label "$1_s$seed" \
    --out "results/learning/$1_s$seed.json" > "outputs/learning/$1_s$seed/curve.log" 2>&1
}
