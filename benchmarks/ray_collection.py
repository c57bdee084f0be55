"""Collection throughput: the Ray collector against the local multi-process collector, same workers.

Builds the training app's collector (``python -m velcro_rl.train`` with the default experiment on
``env=case1``) twice, with ``collector.num_collectors=N`` worker processes each:

* ``local``: ``train.async_collection=true`` (TorchRL's multi-process asynchronous collector);
* ``ray``: ``collector=ray`` (TorchRL's Ray collector on a local Ray cluster started for it),

then pulls batches for ``--seconds`` after the first one (start-up and kernel compilation excluded)
with no learning in between, and reports collected decisions per second. Start-up time (build until
the first batch) is reported too. Rounds alternate between the backends; medians are reported. The
LAST stdout line is JSON.

Usage::

    .venv/bin/python benchmarks/ray_collection.py                    # N=2, 60 s each, 3 rounds
    .venv/bin/python benchmarks/ray_collection.py --workers 2 --seconds 30 --rounds 1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, machine_info, save_and_emit  # noqa: E402


def measure(backend: str, workers: int, seconds: float, root: Path) -> dict:
    """Decisions per second of one collector, excluding its start-up."""
    import torch
    from hydra import compose, initialize_config_dir

    from velcro_rl.train import CONF_DIR, Trainer

    torch.set_num_threads(1)
    overrides = ["env=case1", "logger=none", f"collector.num_collectors={workers}", "train.progress=false"]
    overrides += ["collector=ray"] if backend == "ray" else ["train.async_collection=true"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose("train", overrides=overrides)
    start = time.perf_counter()
    trainer = Trainer(cfg, run_dir=root / f"{backend}_{time.time_ns()}")
    trainer.build()
    try:
        it = iter(trainer.collector)
        next(it)
        startup = time.perf_counter() - start
        frames, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            frames += next(it).numel()
        elapsed = time.perf_counter() - t0
    finally:
        trainer.close()
    return {"backend": backend, "workers": workers, "decisions": frames, "seconds": elapsed,
            "decisions_per_s": frames / elapsed, "startup_s": startup}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "ray_collection.json")
    args = ap.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="velcro_ray_"))
    rows = []
    for r in range(args.rounds):
        for backend in ("local", "ray"):
            rows.append({"round": r, **measure(backend, args.workers, args.seconds, root)})
            x = rows[-1]
            print(f"round {r} {backend:<6} {x['decisions_per_s']:7.1f} decisions/s  "
                  f"(start-up {x['startup_s']:.1f} s, {x['decisions']} decisions)", flush=True)
    med = {b: statistics.median(x["decisions_per_s"] for x in rows if x["backend"] == b) for b in ("local", "ray")}
    startup = {b: statistics.median(x["startup_s"] for x in rows if x["backend"] == b) for b in ("local", "ray")}
    result = {"benchmark": "ray_collection", "workers": args.workers, "seconds": args.seconds, "rounds": args.rounds,
              "median_decisions_per_s": med, "median_startup_s": startup, "ray_over_local": med["ray"] / med["local"],
              "runs": rows, "machine": machine_info()}
    return save_and_emit(args.out, result)


if __name__ == "__main__":
    main()
