"""Where the vision estimator errs: held-out errors by peeled extent and by whether the camera sees
the boundary.

Loads a vision estimator (default: the shipped ``pretrained/vision_estimator.pt``) and the dataset it
was fitted on (``train_estimator kind=vision`` writes ``dataset.pt``; the shipped estimator's is
remade by the command in ``pretrained/README.md``), takes the same held-out episodes as the fit (its
``fit.held_out`` and ``fit.seed``) and reports, per image, the boundary position error (cm) and the
normal and direction errors (degrees), binned by the peeled fraction and by visibility: whether the
true boundary point, projected into the frame, lies in front of everything drawn there
(:mod:`velcro_rl.baselines.occlusion`; hidden = the flap or the gripper stands in front of it).
Prints a table; the LAST stdout line is JSON.

Usage::

    MUJOCO_GL=egl .venv/bin/python studies/baselines/vision_estimator_errors.py --dataset outputs/vision_data_v2/dataset.pt
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, machine_info, save_and_emit, utc_now  # noqa: E402

PEELED_BINS = ((0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.01))
DATA_KEYS = ("env", "seed", "episodes", "max_random", "image_size", "image_rate")


def _check_pairing(meta: dict, dataset: dict) -> None:
    """The held-out split is only held out for the dataset the estimator was fitted on."""
    fitted_on = meta.get("config", {}).get("data", {})
    theirs = dataset["config"]
    mismatched = {k: (fitted_on.get(k), theirs.get(k)) for k in DATA_KEYS
                  if k in fitted_on and fitted_on.get(k) != theirs.get(k)}
    if mismatched:
        raise SystemExit(f"the dataset is not the one this estimator was fitted on (estimator's vs dataset's: "
                         f"{mismatched}): its held-out split would mix in training images")


def per_image_errors(model, held_out: dict) -> dict[str, np.ndarray]:
    """Each held-out image's position (cm), normal and direction (degrees) errors."""
    import torch

    from velcro_rl.baselines.estimators.vision_data import images

    parts = []
    with torch.no_grad():
        for i in range(0, int(held_out["rgb"].shape[0]), 128):
            parts.append(model(images(held_out, slice(i, i + 128))))
    point, normal, direction = (torch.cat([p[j] for p in parts]).double().numpy() for j in range(3))

    def degrees(a, b):
        return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))

    return {"position_cm": np.linalg.norm(point - held_out["point_cm"].double().numpy(), axis=-1),
            "normal_deg": degrees(normal, held_out["normal"].double().numpy()),
            "direction_deg": degrees(direction, held_out["direction"].double().numpy())}


def visibility(held_out: dict, dataset_config: dict, tolerance: float) -> np.ndarray:
    """Per image: 1 seen, 0 hidden, -1 outside the frame (the camera of the dataset's env)."""
    from velcro_rl.baselines.occlusion import CameraView
    from velcro_rl.envs import load, spec

    env = load(dataset_config["env"], seed=0, **dataset_config.get("task_kwargs", {}))
    env.reset()
    camera = CameraView.of(env.physics, spec.CAMERA)  # fixed in the world: one pose for every episode
    depth = held_out["depth"].float().numpy()[:, 0]
    points = held_out["point_cm"].double().numpy() / 100.0
    seen = [camera.boundary_visible(d, p, tolerance) for d, p in zip(depth, points)]
    return np.array([-1 if s is None else int(s) for s in seen])


def _row(errors: dict[str, np.ndarray], mask: np.ndarray) -> dict:
    row = {"images": int(mask.sum())}
    for key, values in errors.items():
        row[f"{key}_median"] = float(np.median(values[mask])) if mask.any() else None
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--estimator", default=str(REPO / "pretrained" / "vision_estimator.pt"))
    parser.add_argument("--dataset", required=True, help="the dataset.pt the estimator was fitted on")
    parser.add_argument("--tolerance", type=float, default=None, help="depth slack of the visibility test (m)")
    parser.add_argument("--out", default=str(REPO / "results" / "baselines" / "vision_estimator_errors.json"))
    args = parser.parse_args()

    import torch

    from velcro_rl.baselines.estimators.vision import load_vision_estimator
    from velcro_rl.baselines.estimators.vision_data import (
        load_image_dataset,
        split_images,
    )
    from velcro_rl.baselines.occlusion import DEFAULT_TOLERANCE_M

    torch.set_num_threads(1)
    tolerance = DEFAULT_TOLERANCE_M if args.tolerance is None else float(args.tolerance)
    model, meta = load_vision_estimator(args.estimator)
    dataset = load_image_dataset(args.dataset)
    _check_pairing(meta, dataset)
    fit = meta.get("config", {}).get("fit", {})
    _, held_out = split_images(dataset, float(fit.get("held_out", 0.1)), seed=int(fit.get("seed", 0)))
    errors = per_image_errors(model, held_out)
    seen = visibility(held_out, dataset["config"], tolerance)
    peeled = held_out["peeled"].numpy()

    everything = np.ones(len(seen), bool)
    by_peeled = {}
    for lo, hi in PEELED_BINS:
        mask = (peeled >= lo) & (peeled < hi)
        by_peeled[f"{int(100 * lo)}-{min(100, int(100 * hi))}"] = {
            **_row(errors, mask), "hidden_share": float(np.mean(seen[mask] == 0)) if mask.any() else None}
    by_view = {"seen": _row(errors, seen == 1), "hidden": _row(errors, seen == 0), "out_of_frame": _row(errors, seen == -1)}
    result = {"benchmark": "vision_estimator_errors", "date_utc": utc_now(), "estimator": str(args.estimator),
              "dataset": str(args.dataset), "held_out_images": int(len(seen)),
              "held_out_episodes": int(held_out["episode"].unique().numel()), "tolerance_m": tolerance,
              "all": _row(errors, everything), "hidden_share": float(np.mean(seen == 0)),
              "by_peeled": by_peeled, "by_view": by_view}

    print(f"{'held-out images':<18}{'n':>6}{'pos cm':>9}{'normal':>9}{'dir':>9}{'hidden':>9}")
    for name, row in [("all", {**result["all"], "hidden_share": result["hidden_share"]}),
                      *((f"peeled {k} %", v) for k, v in by_peeled.items()), *by_view.items()]:
        if not row["images"]:
            print(f"{name:<18}{0:>6}")
            continue
        hidden = row.get("hidden_share")
        print(f"{name:<18}{row['images']:>6}{row['position_cm_median']:>9.1f}{row['normal_deg_median']:>9.1f}"
              f"{row['direction_deg_median']:>9.1f}{'' if hidden is None else f'{100 * hidden:>8.0f}%'}")
    save_and_emit(Path(args.out), result, machine=machine_info())


if __name__ == "__main__":
    main()
