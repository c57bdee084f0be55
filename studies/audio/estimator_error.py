"""How far is the audio reward from the true one? The estimator's error on test-set episodes.

For each room-noise level (``--noise``, default 0.1, 1.0 and 2.0: a quiet room, one whose noise RMS
equals a release burst's mean envelope, and one twice as loud, where the estimator breaks down), fits an :class:`~velcro_rl.audio.AudioRewardEstimator` on
one reference peel (GeomGreedy on a case-``--case`` draw, env seed ``--reference-seed``), then runs
``--episodes`` test-set episodes (``velcro_rl.envs.test_set(case)``, episode ``j`` on geometry ``j``
with env seed ``j``) of GeomGreedy and of a uniformly random policy, and compares, action by action,
the estimate from the action's sound with the simulator's count of hooks broken: the absolute error
of hooks per action (median, 90th percentile; also over the actions that broke hooks and those that
broke none) and of the episode return. The episodes are the same at every noise level (the
microphone changes nothing else), only their sound differs.

Writes ``results/audio/estimator_error.json`` and a figure of the true and estimated reward over one
GeomGreedy episode at each level (``results/audio/estimator_error.png``). The LAST stdout line is JSON.

Usage::

    MUJOCO_GL=egl .venv/bin/python studies/audio/estimator_error.py [--episodes 10] [--noise 0.1 1.0 2.0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, machine_info, save_and_emit, utc_now

OUT = REPO / "results" / "audio"


class RandomPolicy:
    """Uniformly random primitives, seeded."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def __call__(self, timestep) -> int:
        return int(self.rng.integers(6))


def episode(geometry, seed: int, policy_name: str, noise: float, estimator) -> dict:
    """One episode's true and estimated reward per action."""
    from velcro_rl.audio import record_peel
    from velcro_rl.baselines import GeomGreedy

    policy = GeomGreedy() if policy_name == "geom_greedy" else RandomPolicy(10_000 + seed)
    peel = record_peel(geometry, policy=policy, seed=seed, audio_noise=noise, privileged=True)
    n = estimator.action_samples
    estimates = np.array([estimator.estimate(peel.recording[i * n:(i + 1) * n]) for i in range(peel.hooks.size)])
    return {"seed": seed, "outcome": peel.outcome, "actions": int(peel.hooks.size), "true": peel.hooks.tolist(),
            "estimated": estimates.tolist(), "true_return": float(peel.hooks.sum()),
            "estimated_return": float(estimates.sum())}


def errors(episodes: list[dict]) -> dict:
    """Absolute errors of hooks per action and of the return, over ``episodes``."""
    true = np.concatenate([e["true"] for e in episodes])
    est = np.concatenate([e["estimated"] for e in episodes])
    err = np.abs(est - true)
    ret = np.array([abs(e["estimated_return"] - e["true_return"]) for e in episodes])
    rel = np.array([abs(e["estimated_return"] - e["true_return"]) / max(e["true_return"], 1.0) for e in episodes])
    broke = true > 0

    def stats(x):
        return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)), "mean": float(np.mean(x))} \
            if x.size else None

    return {"actions": int(true.size), "actions_breaking_hooks": int(broke.sum()),
            "mean_true_hooks_per_action": float(true.mean()),
            "per_action": stats(err), "per_action_breaking": stats(err[broke]), "per_action_silent": stats(err[~broke]),
            "silent_actions_heard_over_half_a_hook": float(np.mean(est[~broke] > 0.5)) if (~broke).any() else None,
            "return": stats(ret), "return_relative": stats(rel),
            "true_return_mean": float(np.mean([e["true_return"] for e in episodes])),
            "estimated_return_mean": float(np.mean([e["estimated_return"] for e in episodes]))}


def figure(rows: dict, path: Path) -> str | None:
    """True and estimated reward per action of the first GeomGreedy episode, one panel per noise level."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    levels = list(rows)
    fig, axes = plt.subplots(len(levels), 1, figsize=(8, 2.6 * len(levels)), sharex=True, squeeze=False)
    for ax, noise in zip(axes[:, 0], levels):
        ep = rows[noise]["geom_greedy"][0]
        x = np.arange(1, ep["actions"] + 1)
        ax.bar(x, ep["true"], color="0.75", label="true (hooks broken)")
        ax.plot(x, ep["estimated"], "o-", ms=3, lw=1, color="tab:red", label="estimated from sound")
        ax.set_ylabel("hooks per action")
        ax.set_title(f"room noise {noise}: return {ep['true_return']:.0f} true, {ep['estimated_return']:.1f} "
                     "estimated", fontsize=9)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("action")
    fig.suptitle("Audio reward on a GeomGreedy peel (case 2, test geometry 0)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=10, help="test-set episodes per policy")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.1, 1.0, 2.0], help="room-noise levels")
    parser.add_argument("--reference-seed", type=int, default=12345)
    parser.add_argument("--out", type=Path, default=OUT / "estimator_error.json")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from velcro_rl.audio import AudioRewardEstimator
    from velcro_rl.envs import test_set

    geometries = test_set(args.case)[: args.episodes]
    started = time.perf_counter()
    rows, result = {}, {"study": "audio estimator error", "case": args.case, "episodes": args.episodes,
                        "reference": f"GeomGreedy, case{args.case} draw, env seed {args.reference_seed}",
                        "levels": {}}
    for noise in args.noise:
        estimator = AudioRewardEstimator().fit_reference(f"case{args.case}", seed=args.reference_seed,
                                                         audio_noise=noise)
        rows[noise] = {name: [episode(g, j, name, noise, estimator) for j, g in enumerate(geometries)]
                       for name in ("geom_greedy", "random")}
        result["levels"][str(noise)] = {"estimator": estimator.info,
                                        **{name: errors(eps) for name, eps in rows[noise].items()}}
        print(f"noise {noise}: " + ", ".join(
            f"{name} per action median {r['per_action']['median']:.2f} p90 {r['per_action']['p90']:.2f}, return "
            f"median {r['return']['median']:.1f} p90 {r['return']['p90']:.1f}"
            for name, r in result["levels"][str(noise)].items() if name != "estimator"), flush=True)
    result["figure"] = figure(rows, args.out.with_suffix(".png"))
    result["seconds"] = round(time.perf_counter() - started, 1)
    result["command"] = "python studies/audio/estimator_error.py " + " ".join(argv if argv is not None else sys.argv[1:])
    result["machine"] = machine_info()
    result["date_utc"] = utc_now()
    return save_and_emit(args.out, result, episodes_detail={str(k): v for k, v in rows.items()})


if __name__ == "__main__":
    main()
