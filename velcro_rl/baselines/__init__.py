"""Scripted baselines: ``GeomGreedy`` (privileged boundary geometry) and ``OpenLoop``."""

from velcro_rl.baselines.scripted import GeomGreedy, OpenLoop, best_aligned_action

__all__ = ["GeomGreedy", "OpenLoop", "best_aligned_action"]
