#!/usr/bin/env bash
# Sets up the project's virtual environment (once) and runs a job in it.
#   bash scripts/run.sh train [hydra overrides...]   # the main job: python -m velcro_rl.train
#   bash scripts/run.sh test  [pytest args...]       # the test suite
#   bash scripts/run.sh evaluate [hydra overrides...]
#   bash scripts/run.sh python ...                   # anything else inside the venv
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-}"
if [ -z "$PYTHON" ]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1; then PYTHON="$candidate"; break; fi
  done
fi
"$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11), f"velcro-rl needs Python >= 3.11, found {sys.version}"'

VENV=.venv
STAMP="$VENV/.installed-$(cat pyproject.toml scripts/run.sh | sha1sum | cut -c1-12)"
if [ ! -f "$STAMP" ]; then
  echo "[velcro-rl] setting up $VENV (first run: a few minutes)" >&2
  [ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  "$VENV/bin/python" -m pip install --quiet -e '.[dev,ray,vision]'
  rm -f "$VENV"/.installed-*
  touch "$STAMP"
fi

# Headless rendering: MUJOCO_GL=egl (Mesa's software EGL) unless the user chose a backend. velcro_rl
# loads triton's LLVM before Mesa's, so egl and the TorchRL stack share a process (velcro_rl/_gl_order.py).
if [ -z "${MUJOCO_GL:-}" ] && { ldconfig -p 2>/dev/null | grep -q 'libEGL\.so'; }; then
  export MUJOCO_GL=egl  # only where an EGL library exists (elsewhere dm_control picks its default)
fi
export WANDB_MODE="${WANDB_MODE:-offline}"
job="${1:-train}"
shift || true
case "$job" in
  train)    exec "$VENV/bin/python" -m velcro_rl.train "$@" ;;
  evaluate) exec "$VENV/bin/python" -m velcro_rl.evaluate "$@" ;;
  test)     exec "$VENV/bin/python" -m pytest -q "$@" ;;
  python)   exec "$VENV/bin/python" "$@" ;;
  *) echo "usage: bash scripts/run.sh {train|evaluate|test|python} [args...]" >&2; exit 2 ;;
esac
