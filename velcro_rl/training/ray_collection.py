"""Collection on a Ray cluster: TorchRL's Ray collector, set up for the training loop (``collector=ray``).

``make_ray_collector`` starts (or joins) a Ray cluster and builds ``Collector(backend="ray")`` with one
remote collector per env factory. Weights go to the remote policies through Ray's object store
(:class:`ObjectStoreWeightUpdater`): TorchRL's default Ray scheme opens a torch.distributed (Gloo)
group whose 60 s connection timeout a loaded machine misses while the remote workers are still
importing torch and building their envs (measured here: ``DistStoreError: wait timeout after
60000ms`` with the workers not yet up).

Needs ``pip install 'velcro-rl[ray]'``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

from tensordict import TensorDict
from torchrl.collectors.weight_update import RayWeightUpdater

log = logging.getLogger("velcro_rl.train")

RAY_EXTRA_HINT = "collector=ray needs Ray: pip install 'velcro-rl[ray]'"


class ObjectStoreWeightUpdater(RayWeightUpdater):
    """Push the policy's weights (parameters and buffers, e.g. the exploration epsilon) to every remote
    collector through ``ray.put``. Built before its collector exists (the remote workers are created
    by the collector), then bound to it with :meth:`bind`."""

    def __init__(self, policy):  # noqa: D107 - the base's remote_collectors come from the bound collector
        self.policy_weights = TensorDict.from_module(policy).data
        self.max_interval = 0
        self._batches_since_weight_update: list[int] = []

    @property
    def remote_collectors(self) -> list:
        collector = self.collector
        if collector is None:
            raise RuntimeError("ObjectStoreWeightUpdater: bind() it to its Ray collector first")
        return collector.remote_collectors

    def bind(self, collector) -> None:
        """Attach to the Ray collector whose remote workers receive the weights."""
        if self.collector is not collector:
            self.register_collector(collector)
        self._batches_since_weight_update = [0] * len(collector.remote_collectors)


def make_ray_collector(env_fns: Sequence[Callable], policy, cfg, **collector_kwargs):
    """``(collector, started_cluster)``: a Ray collector over ``env_fns`` (one remote worker each).

    ``cfg`` is the ``collector`` config (:class:`velcro_rl.training.config.CollectorConfig`): an existing
    cluster at ``ray_address``, else a local one with ``ray_num_cpus`` (default: one per worker) that
    the caller stops with ``ray.shutdown()`` when ``started_cluster``.
    """
    try:
        import ray
    except ImportError as err:
        raise RuntimeError(RAY_EXTRA_HINT) from err
    from torchrl.collectors import Collector

    if cfg.ray_address:
        init = {"address": cfg.ray_address}
    else:
        init = {"num_cpus": int(cfg.ray_num_cpus or len(env_fns)), "include_dashboard": False, "log_to_driver": False}
    started = not ray.is_initialized() and not cfg.ray_address
    remote = {"num_cpus": 1, "memory": int(float(cfg.ray_memory_gb) * 2**30)}
    # the Ray collector treats total_frames=-1 as "nothing to collect"; the training loop has its own budget
    collector_kwargs["total_frames"] = 2**62
    updater = ObjectStoreWeightUpdater(policy)
    log.info("Ray collector: %d remote workers on %s", len(env_fns), cfg.ray_address or "a local cluster")
    collector = Collector(list(env_fns), policy, backend="ray", sync=False,
                          backend_options={"ray_init_config": init, "remote_configs": remote,
                                           "weight_updater": updater}, **collector_kwargs)
    updater.bind(collector)
    collector.update_policy_weights_()  # the remote copies start from these weights
    return collector, started


__all__ = ["make_ray_collector", "ObjectStoreWeightUpdater", "RAY_EXTRA_HINT"]
