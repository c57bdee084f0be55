"""Training application: ``python -m velcro_rl.train`` (console script ``velcro-train``).

Examples::

    python -m velcro_rl.train                                   # default: multi-step DRQN, case 1, <= 60 min
    python -m velcro_rl.train experiment=smoke logger=csv       # a complete run in a few minutes
    python -m velcro_rl.train -m agent=multistep,singlestep obs=full,no_force,no_position   # Table I sweep
    python -m velcro_rl.train -m tau=1,2,4,8                    # Table II (tau ablation)
    python -m velcro_rl.train resume=outputs/2026-12-12/01-02-03 train.max_minutes=120

The run itself is :class:`velcro_rl.training.trainer.Trainer` (:func:`train` runs one programmatically);
this module composes the Hydra config and prints the run's summary as the last stdout line.
"""

from __future__ import annotations

import json
import logging
import math
import sys

import hydra
from omegaconf import DictConfig

from velcro_rl.training.logger import run_tags
from velcro_rl.training.resume import apply_leaf_overrides, schema_config
from velcro_rl.training.trainer import Trainer, train
from velcro_rl.utils.resources import conf_dir

__all__ = ["CONF_DIR", "Trainer", "apply_leaf_overrides", "main", "run_tags", "schema_config", "train"]

log = logging.getLogger("velcro_rl.train")
CONF_DIR = conf_dir()


def _hydra_runtime() -> tuple[list[str], dict, str | None]:
    """``(task overrides, config-group choices, output dir)`` of the Hydra launch (empty outside Hydra)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        hc = HydraConfig.get()
        return list(hc.overrides.task), dict(hc.runtime.choices), hc.runtime.output_dir
    except Exception:  # noqa: BLE001 - not under Hydra
        return [], {}, None


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="train")
def _hydra_main(cfg: DictConfig) -> float | None:
    overrides, choices, output_dir = _hydra_runtime()
    summary = train(cfg, run_dir=cfg.run_dir or output_dir, overrides=overrides, groups=choices)
    last = summary.get("last_eval") or {}
    print(json.dumps({"run_dir": summary["run_dir"], "frames": summary["counters"]["frames"],
                      "episodes": summary["counters"]["episodes"], "val_eta": last.get("eta"),
                      "val_G": last.get("G"), "exit_status": summary["exit_status"]}))
    if summary["stop_reason"]:
        log.error("training stopped: %s", summary["stop_reason"])
    if summary["exit_status"]:
        sys.stdout.flush()
        raise SystemExit(summary["exit_status"])
    eta = last.get("eta")
    return None if eta is None or (isinstance(eta, float) and math.isnan(eta)) else float(eta)


def main() -> None:
    """Console-script entry point (``velcro-train``)."""
    _hydra_main()


if __name__ == "__main__":
    # Run the importable module's copy: launchers that pickle the task function to other processes
    # (joblib's loky, submitit) then pickle it by reference, not this __main__ copy by value.
    from velcro_rl import train as _importable

    _importable.main()
