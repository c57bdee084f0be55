"""Collection speed of the TorchRL velcro env, and the wrapper's overhead per primitive step.

Measures, with a uniform random policy and one torch thread per process:

* ``raw``: a bare dm_control loop (``env.step`` on ``velcro_rl.envs.load(name)``), ms per primitive step;
* ``wrapped``: the full TorchRL pipeline at ``tau=1`` (DMControlWrapper + macro transform + DoubleToFloat
  + normalisation + InitTracker/StepCounter/RewardSum), ``env.rollout``, ms per primitive step. Each repeat
  builds both from the same seed and replays the same random actions, so both simulate identical episodes
  (a step's cost depends on the state); the two run back to back, in alternating order; medians of repeats;
* ``wrapper_own``: inside the wrapped run, the time not spent in the dm_control env's ``step``/``reset``
  (the TorchRL side alone), and ``overhead_ratio_in_run`` = wrapped / (wrapped - own);
* primitive steps/s and decisions/s of the multi-step env (``--tau``, default 8) with 1 and 2 workers
  (``ParallelEnv`` for 2), and so the mean primitives per decision of a random policy;
* the mean primitives per decision when GeomGreedy chooses the primitives (``--geom-greedy-decisions``);
* gradient updates per second of the default training config (``--updates``).

Prints a table, then as its LAST stdout line one JSON object with every figure. ``--fake`` runs on the fake
env of tests/fake_velcro.py instead (its steps are ~100x cheaper, so its overhead ratio is not meaningful
for the real simulator). ``--force-stats`` also prints the distribution of the per-primitive peak fingertip
force under the random policy (what the force stop rule's threshold is compared with).

Usage::

    .venv/bin/python benchmarks/collection.py --name case1
    .venv/bin/python benchmarks/collection.py --fake
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from velcro_rl.envs.torchrl_env import (  # noqa: E402
    EnvConfig,
    estimate_normalizer_state,
    make_dm_env,
    make_env,
)


def fake_factory(seed, time_limit=200):
    """dm_env factory for the fake env (module level: picklable for ParallelEnv workers)."""
    sys.path.insert(0, os.path.join(ROOT, "tests"))
    import fake_velcro

    return fake_velcro.load(seed=seed, time_limit=time_limit)


def raw_ms_per_step(dm_env, actions: np.ndarray) -> float:
    """Bare dm_control loop over ``actions``: ms per primitive step (resets after a last step included)."""
    dm_env.reset()
    t0 = time.perf_counter()
    for a in actions:
        ts = dm_env.step(a)
        if ts.last():
            dm_env.reset()
    return 1e3 * (time.perf_counter() - t0) / len(actions)


class ReplayActions:
    """Policy that plays a fixed action sequence (one-hot), so the wrapped env simulates exactly what the raw
    loop simulated: same seed, same actions, same episodes -> the time difference is the wrapper's."""

    def __init__(self, actions: np.ndarray, n_actions: int):
        self.actions = torch.as_tensor(actions, dtype=torch.long)
        self.n_actions = n_actions
        self.t = 0

    def __call__(self, td):
        td.set("action", torch.nn.functional.one_hot(self.actions[self.t], self.n_actions).long())
        self.t += 1
        return td


def _timed(fn, acc: list):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[0] += time.perf_counter() - t0

    return wrapper


def wrapped_ms_per_step(env, actions: np.ndarray, n_actions: int) -> tuple[float, float]:
    """TorchRL rollout (tau=1: one primitive per decision) replaying ``actions``.

    Returns (ms per primitive step, ms per step spent outside the dm_control env's own ``step``/``reset``,
    i.e. the wrapper's own cost measured inside the same run).
    """
    dm_env = env.base_env._env
    inside = [0.0]
    dm_env.step = _timed(type(dm_env).step.__get__(dm_env), inside)
    dm_env.reset = _timed(type(dm_env).reset.__get__(dm_env), inside)
    try:
        with torch.no_grad():
            t0 = time.perf_counter()
            td = env.rollout(len(actions), ReplayActions(actions, n_actions), break_when_any_done=False)
            dt = time.perf_counter() - t0
    finally:
        del dm_env.step, dm_env.reset
    assert int(td["next", "macro_steps"].sum()) == len(actions)
    return 1e3 * dt / len(actions), 1e3 * (dt - inside[0]) / len(actions)


def rollout_rates(env, decisions: int) -> tuple[float, float, float]:
    """Random-policy ``env.rollout``: (ms per primitive, primitives/s, decisions/s), batch dims summed."""
    with torch.no_grad():
        t0 = time.perf_counter()
        td = env.rollout(decisions, break_when_any_done=False)
        dt = time.perf_counter() - t0
    primitives = int(td["next", "macro_steps"].sum())
    n_decisions = td["next", "done"].numel()
    return 1e3 * dt / primitives, primitives / dt, n_decisions / dt


class _TimeStepView:
    """The parts of a dm_env TimeStep that a scripted policy reads, from a TorchRL observation."""

    def __init__(self, td, keys, first: bool):
        self.observation = {k: td.get(k).numpy() for k in keys}
        self._first = first

    def first(self) -> bool:
        return self._first


def geom_greedy_primitives_per_decision(name: str, tau: int, decisions: int) -> float:
    """Mean primitives per decision when GeomGreedy picks each decision's primitive and the macro
    transform (default force threshold, ``tau``) repeats it while the fingertip force stays weak."""
    from velcro_rl.baselines import GeomGreedy
    from velcro_rl.envs import spec as S

    keys = (S.POSITION, *S.PRIVILEGED_KEYS)
    env = make_env(EnvConfig(name=name, seed=0, tau=tau, normalize=False, task_kwargs={"privileged": True}))
    try:
        policy, td, first, primitives = GeomGreedy(), env.reset(), True, 0
        for _ in range(decisions):
            action = policy(_TimeStepView(td, keys, first))
            td.set("action", torch.nn.functional.one_hot(torch.tensor(action), S.NUM_ACTIONS))
            nxt = env.step(td)["next"]
            primitives += int(nxt.get("macro_steps"))
            if bool(nxt.get("done")):
                td, first = env.reset(), True
            else:
                td, first = nxt, False
        return primitives / decisions
    finally:
        env.close()


def update_steps_per_s(args) -> float | None:
    """Gradient updates per second of the default training config (sequence double DQN on ``[B, T]``
    replayed slices, the default Q-network, ``tau=args.tau``), timed on real collected data.

    Collects random-policy decisions into the replay until it can sample, then times
    ``args.updates`` optimiser steps (loss, backward, clip, step, target update). ``None`` with
    ``--updates 0``.
    """
    if args.updates <= 0:
        return None
    import tempfile

    from velcro_rl.train import Trainer

    cfg = {"env": {"name": args.name, "tau": args.tau, "norm_steps": 50}, "tau": args.tau,
           "train": {"async_collection": False, "progress": False, "frames_per_batch": 50,
                     "updates_per_batch": 1, "init_random_frames": 10**9},
           "eval": {"episodes": 0}, "logger": {"backend": "none"}}
    if args.fake:
        cfg["env_factory"] = "collection:_fake_loader"
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = Trainer(cfg, run_dir=run_dir)
        trainer.build()
        try:
            batches = iter(trainer.collector)
            need = trainer.replay_cfg.batch_size * trainer.replay_cfg.slice_len
            while len(trainer.replay) < need:
                trainer.ingestor.ingest(next(batches))
            trainer.learner.update(1)  # warm-up
            t0 = time.perf_counter()
            trainer.learner.update(args.updates)
            return args.updates / (time.perf_counter() - t0)
        finally:
            trainer.close()


def _fake_loader(name_or_geometry=None, seed=None, **kwargs):
    """``env_factory`` for ``--fake`` (the training app's loader signature)."""
    return fake_factory(seed)


def force_stats(dm_env, steps: int, rng: np.random.Generator) -> dict:
    """Quantiles of the per-primitive peak force under random actions, for both force measures:
    ``net`` = max_t |F1 + F2| (the stop rule's default) and ``finger`` = max_t max(|F1|, |F2|)."""
    peaks = {"net": [], "finger": []}
    dm_env.reset()
    for a in rng.integers(0, dm_env.action_spec().num_values, size=steps):
        ts = dm_env.step(a)
        t = np.asarray(ts.observation["tactile"])
        peaks["net"].append(np.linalg.norm(t[:, 0:3] + t[:, 6:9], axis=1).max())
        peaks["finger"].append(max(np.linalg.norm(t[:, 0:3], axis=1).max(), np.linalg.norm(t[:, 6:9], axis=1).max()))
        if ts.last():
            dm_env.reset()
    probs = [0.1, 0.25, 0.5, 0.75, 0.9]
    out = {}
    for measure, values in peaks.items():
        for p, v in zip(probs, np.quantile(values, probs)):
            out[f"{measure}_force_q{int(p * 100)}"] = float(v)
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fake", action="store_true", help="use tests/fake_velcro.py instead of the simulator")
    parser.add_argument("--name", default="case1", help="registered env for velcro_rl.envs.load")
    parser.add_argument("--steps", type=int, default=None, help="primitive steps per overhead repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--decisions", type=int, default=None, help="decisions per worker for the rates")
    parser.add_argument("--tau", type=int, default=8)
    parser.add_argument("--stop-rule", default="force", choices=["force", "displacement"])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--force-stats", action="store_true")
    parser.add_argument("--updates", type=int, default=20, help="timed gradient updates (0: skip)")
    parser.add_argument("--geom-greedy-decisions", type=int, default=200,
                        help="decisions of GeomGreedy through the macro transform (0: skip)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    steps = args.steps or (2000 if args.fake else 100)
    decisions = args.decisions or (500 if args.fake else 50)

    factory = fake_factory if args.fake else None
    if factory is None:
        import velcro_rl.envs as envs

        if getattr(envs, "load", None) is None:
            parser.error("velcro_rl.envs.load is not available yet: run with --fake")
    cfg = EnvConfig(name=args.name, seed=0, tau=1, stop_rule=args.stop_rule, norm_steps=min(steps, 50))
    norm_state = estimate_normalizer_state(cfg, factory)

    def dm(seed):
        return factory(seed) if factory else make_dm_env(cfg, seed)

    n_actions = dm(0).action_spec().num_values
    raw_ms, wrapped_ms, own_ms = [], [], []
    for repeat in range(args.repeats + 1):  # repeat 0 is a warm-up
        seed = 100 + repeat
        actions = rng.integers(0, n_actions, size=steps if repeat else max(steps // 10, 5))
        raw_env = dm(seed)
        wrapped = make_env(dataclasses.replace(cfg, seed=seed), norm_state=norm_state, dm_env_factory=factory)
        # alternate the order so slow drifts of the machine's load hit both sides alike
        if repeat % 2:
            r, (w, own) = raw_ms_per_step(raw_env, actions), wrapped_ms_per_step(wrapped, actions, n_actions)
        else:
            (w, own), r = wrapped_ms_per_step(wrapped, actions, n_actions), raw_ms_per_step(raw_env, actions)
        wrapped.close()
        if repeat:
            raw_ms.append(r)
            wrapped_ms.append(w)
            own_ms.append(own)
    dm_env = dm(0)
    raw_med, wrapped_med = statistics.median(raw_ms), statistics.median(wrapped_ms)
    result = {
        "env": "fake" if args.fake else str(args.name),
        "raw_ms_per_step": raw_med,
        "wrapped_ms_per_step": wrapped_med,
        "overhead_ratio": wrapped_med / raw_med,
        "overhead_ms_per_step": wrapped_med - raw_med,
        # the wrapper's own time, timed inside the wrapped run (robust to load drift between runs)
        "wrapper_own_ms_per_step": statistics.median(own_ms),
        "overhead_ratio_in_run": statistics.median(w / (w - o) for w, o in zip(wrapped_ms, own_ms)),
        "repeats": args.repeats,
        "steps_per_repeat": steps,
        "tau": args.tau,
        "stop_rule": args.stop_rule,
    }

    macro_cfg = dataclasses.replace(cfg, tau=args.tau)
    for workers in args.workers:
        env = make_env(dataclasses.replace(macro_cfg, num_workers=workers), norm_state=norm_state,
                       dm_env_factory=factory)
        try:
            rollout_rates(env, 3)  # warm-up (worker start-up is not timed)
            _, prim_s, dec_s = rollout_rates(env, decisions)
        finally:
            env.close()
        result[f"primitive_steps_per_s_w{workers}"] = prim_s
        result[f"decisions_per_s_w{workers}"] = dec_s
        result[f"primitives_per_decision_w{workers}"] = prim_s / dec_s

    if not args.fake and args.geom_greedy_decisions > 0:
        result[f"geom_greedy_primitives_per_decision_tau{args.tau}"] = geom_greedy_primitives_per_decision(
            args.name, args.tau, args.geom_greedy_decisions)

    updates = update_steps_per_s(args)
    if updates is not None:
        result["update_steps_per_s"] = updates
    if args.force_stats:
        result.update(force_stats(dm_env, steps, rng))

    print(f"collection benchmark on {result['env']} (1 torch thread per process, random policy)")
    print(f"{'metric':<34}{'value':>12}")
    for key, value in result.items():
        if isinstance(value, float):
            print(f"{key:<34}{value:>12.4g}")
    print(f"raw ms/step repeats:     {[round(v, 4) for v in raw_ms]}")
    print(f"wrapped ms/step repeats: {[round(v, 4) for v in wrapped_ms]}")
    print(f"wrapper-own ms/step:     {[round(v, 4) for v in own_ms]}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
