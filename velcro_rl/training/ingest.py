"""Batch ingestion: a collected batch into the replay buffer, the run's counters and the epsilon schedule.

:class:`BatchIngestor` is the step between the collector and the learner. It makes trajectory ids
unique across collector workers and restarts (a resumed run never glues its first episode to the
last stored one), drops what the policy wrote only for itself (features, Q-values: the loss
recomputes them), stores the transitions, counts decisions, primitives and episodes, steps the
exploration schedule, and returns the batch's ``train/`` metrics (epsilon, returns and outcomes of
the episodes that ended).
"""

from __future__ import annotations

from collections.abc import MutableMapping

from velcro_rl.envs.transforms import WORKER_INDEX

POLICY_INTERMEDIATES = ("tactile_feature", "q_embedding", "q_memory", "action_value", "chosen_action_value")
"""Entries the Q-network writes during collection that the replay does not need."""


class BatchIngestor:
    """Stores collector batches and keeps the counts that budgets, logs and checkpoints read.

    Args:
        replay: the replay buffer (``extend``).
        schedule: the exploration schedule (``step(frames=, episodes=)`` returns epsilon).
        counters: the run's counters; ``frames``, ``primitive_steps``, ``episodes`` and
            ``max_traj_id`` are updated, ``traj_offset`` is read.
        num_collectors: Ray's remote collectors each count trajectories from 0: their ids are
            interleaved by the batch's worker index.
    """

    def __init__(self, replay, schedule, counters: MutableMapping, num_collectors: int = 1):
        self.replay = replay
        self.schedule = schedule
        self.counters = counters
        self.num_collectors = int(num_collectors)

    def ingest(self, batch) -> dict[str, float]:
        """Store ``batch`` (any batch shape) and return its metrics."""
        if batch.ndim > 1:
            batch = batch.reshape(-1)
        traj = batch.get(("collector", "traj_ids"))
        worker = batch.get(WORKER_INDEX, None)
        if worker is not None:  # Ray: every remote collector counts its trajectories from 0
            traj = traj * self.num_collectors + worker.reshape(traj.shape)
        traj = traj + int(self.counters["traj_offset"])
        batch.set(("collector", "traj_ids"), traj)
        self.counters["max_traj_id"] = max(int(self.counters["max_traj_id"]), int(traj.max()))
        drop = [k for k in POLICY_INTERMEDIATES if k in batch.keys()]
        self.replay.extend(batch.exclude(*drop) if drop else batch)
        return self._count(batch)

    def _count(self, batch) -> dict[str, float]:
        n = batch.numel()
        nxt = batch.get("next")
        done = nxt.get("done").reshape(-1)
        n_done = int(done.sum())
        macro = nxt.get("macro_steps", None)
        self.counters["frames"] += n
        self.counters["primitive_steps"] += int(macro.sum()) if macro is not None else n
        self.counters["episodes"] += n_done
        eps = self.schedule.step(frames=n, episodes=n_done)
        metrics = {
            "train/epsilon": eps,
            "train/replay_size": float(len(self.replay)),
            "train/episodes": float(self.counters["episodes"]),
            "train/primitive_steps": float(self.counters["primitive_steps"]),
            "train/reward_per_decision": float(nxt.get("reward").float().mean()),
        }
        if n_done:
            status = nxt.get("status")[done].float()
            metrics["train/episode_return"] = float(nxt.get("episode_reward")[done].float().mean())
            metrics["train/episode_success"] = float(status[:, 0].mean())
            metrics["train/episode_lost_hold"] = float(status[:, 1].mean())
            metrics["train/episode_peeled"] = float(status[:, 3].mean())
            steps = nxt.get("step_count", None)
            if steps is not None:
                metrics["train/episode_decisions"] = float(steps[done].float().mean())
        return metrics
