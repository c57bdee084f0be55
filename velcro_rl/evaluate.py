"""Evaluation application: ``python -m velcro_rl.evaluate`` (console script ``velcro-evaluate``).

Runs a trained checkpoint or a scripted baseline greedily and deterministically on a fixed test set
and writes one JSON report (per-episode results and the paper's summary: ``eta``, ``t_f``, ``G``, the
peeled-fraction histogram)::

    python -m velcro_rl.evaluate checkpoint=outputs/2026-12-12/01-02-03 case=1 episodes=100 workers=2
    python -m velcro_rl.evaluate agent=geom_greedy case=3
    python -m velcro_rl.evaluate -m agent=open_loop,geom_greedy case=1,2,3

The job itself is :func:`velcro_rl.evaluation.runner.run`; the last stdout line is the summary as
one JSON object.
"""

from __future__ import annotations

import json

import hydra
from omegaconf import DictConfig

from velcro_rl.evaluation.runner import (
    evaluate_baseline,
    evaluate_checkpoint,
    run,
    test_geometries,
)
from velcro_rl.utils.resources import conf_dir

__all__ = ["evaluate_baseline", "evaluate_checkpoint", "main", "run", "test_geometries"]

CONF_DIR = conf_dir()


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="evaluate")
def _hydra_main(cfg: DictConfig) -> float | None:
    from hydra.core.hydra_config import HydraConfig

    from velcro_rl.utils.run_control import use_standard_start_method

    use_standard_start_method()  # evaluation workers under hydra/launcher=joblib
    report = run(cfg, output_dir=HydraConfig.get().runtime.output_dir)
    s = report["summary"]
    print(json.dumps({"agent": report["agent"], "case": report["case"], "output": report["output"],
                      **{k: s[k] for k in ("episodes", "eta", "t_f", "G", "peeled_hist")}}))
    return s["eta"]


def main() -> None:
    """Console-script entry point (``velcro-evaluate``)."""
    _hydra_main()


if __name__ == "__main__":
    main()
