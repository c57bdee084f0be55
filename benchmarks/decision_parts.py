"""Where a decision's time goes: the simulator, the policy, and TorchRL's path around them.

Evaluates a checkpoint greedily (``velcro_rl.evaluation.runner.evaluate_checkpoint``, one worker, in this
process, one torch thread, pinned to one core) on the first ``--episodes`` geometries of a test case and
times, per decision:

* ``decision_ms``: the whole evaluation's wall time over its decisions (env build and the first compile
  excluded: the timer starts at the first reset);
* ``physics_ms``: inside it, ``VelcroPhysics.step`` (MuJoCo, the strip, the tactile samples);
* ``policy_ms``: the policy's forward passes (the outermost ``TensorDictSequential``: encoder, LSTM, Q-head);
* ``rest_ms``: the remainder: the dm_control task, TorchRL's wrapper and transforms, the rollout's
  tensordict bookkeeping.

It says which part a faster collection has to cut. The LAST stdout line is one JSON object.

Usage::

    .venv/bin/python benchmarks/decision_parts.py
    .venv/bin/python benchmarks/decision_parts.py --checkpoint pretrained/multistep --case 3 --episodes 20
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import contextlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, emit_json, machine_info
from sim_speed import pin_to_one_cpu


@contextlib.contextmanager
def timed(owner, name: str, totals: dict, key: str, outermost: bool = False):
    """Adds the wall time of every call of ``owner.name`` to ``totals[key]`` while active
    (``outermost``: nested calls of the same method are counted once)."""
    original = getattr(owner, name)
    depth = [0]

    def wrapper(*args, **kwargs):
        depth[0] += 1
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            depth[0] -= 1
            if depth[0] == 0 or not outermost:
                totals[key] += time.perf_counter() - start

    setattr(owner, name, wrapper)
    try:
        yield
    finally:
        setattr(owner, name, original)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=str(REPO / "pretrained" / "multistep"))
    p.add_argument("--case", type=int, default=2)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--cpu", type=int, default=None, help="CPU to pin to [first allowed]")
    args = p.parse_args(argv)
    cpu = pin_to_one_cpu(args.cpu)

    import torch
    from dm_control.rl import control
    from tensordict.nn import TensorDictSequential

    from velcro_rl.envs.physics import VelcroPhysics
    from velcro_rl.evaluation.runner import evaluate_checkpoint, test_geometries

    torch.set_num_threads(1)
    totals = {"physics": 0.0, "policy": 0.0, "first_reset": None}
    original_reset = control.Environment.reset

    def reset(self):  # the clock starts at the first episode: loading and compiling are not a decision's
        if totals["first_reset"] is None:
            totals["first_reset"] = time.perf_counter()
        return original_reset(self)

    control.Environment.reset = reset
    try:
        with timed(VelcroPhysics, "step", totals, "physics"), \
                timed(TensorDictSequential, "forward", totals, "policy", outermost=True):
            results, _ = evaluate_checkpoint(args.checkpoint, test_geometries(args.case, args.episodes), workers=1)
            end = time.perf_counter()
    finally:
        control.Environment.reset = original_reset
    decisions = sum(r.decisions for r in results)
    wall = end - totals["first_reset"]
    per = {key: 1e3 * value / decisions for key, value in (("decision_ms", wall), ("physics_ms", totals["physics"]),
                                                          ("policy_ms", totals["policy"]))}
    per["rest_ms"] = per["decision_ms"] - per["physics_ms"] - per["policy_ms"]
    print(f"{args.checkpoint}, case {args.case}: {len(results)} episodes, {decisions} decisions (cpu {cpu})")
    for key, value in per.items():
        print(f"  {key:12s} {value:6.2f} ms  ({100 * value / per['decision_ms']:3.0f} %)")
    result = {"benchmark": "decision_parts", "checkpoint": str(args.checkpoint), "case": args.case,
              "episodes": len(results), "decisions": decisions, "per_decision": per,
              "decisions_per_s": 1e3 / per["decision_ms"], "cpu": cpu, "machine": machine_info()}
    emit_json(result)
    return result


if __name__ == "__main__":
    main()
