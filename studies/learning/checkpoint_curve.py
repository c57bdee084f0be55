"""Success against training minutes: every checkpoint of a run, evaluated greedily on the test cases.

The learning-efficiency study (issue "The paper's method at the paper's level") compares recipes at
equal wall-clock. Its runs keep a checkpoint every 15 minutes (``checkpoint.every_minutes=15
checkpoint.keep=20``); this script evaluates each checkpoint greedily on the first ``--episodes``
geometries of each ``--cases`` test set (the same episodes as ``python -m velcro_rl.evaluate``:
episode ``j`` on geometry ``j``, env seed ``j``) and writes one JSON per run: for every checkpoint its
training minutes, decisions and updates, and per case the summary and every episode's success (so two
runs can be compared episode by episode).

    python studies/learning/checkpoint_curve.py outputs/study/base_s0 --out results/learning/base_s0.json

It resumes: checkpoints already in ``--out`` (same cases and episodes) are not evaluated again, so it
can run while training goes on and again at the end. The LAST stdout line is the curve as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import machine_info, save_and_emit  # noqa: E402

from velcro_rl.evaluation.metrics import summarize  # noqa: E402
from velcro_rl.evaluation.runner import evaluate_checkpoint, test_geometries  # noqa: E402
from velcro_rl.utils.checkpoint import CheckpointError, load_checkpoint  # noqa: E402


def complete_checkpoints(run_dir: Path) -> list[Path]:
    """The run's complete checkpoints (those with a manifest), oldest first."""
    root = run_dir / "checkpoints"
    return sorted(p for p in root.glob("step_*") if (p / "manifest.json").is_file()) if root.is_dir() else []


def evaluate_point(ckpt: Path, cases: list[int], episodes: int, workers: int) -> dict:
    """One curve point: the checkpoint's counters and, per case, its greedy summary and successes."""
    state, _ = load_checkpoint(ckpt)
    counters = state["counters"]
    point = {"checkpoint": ckpt.name, "minutes": float(counters["train_seconds"]) / 60.0,
             "decisions": int(counters["frames"]), "updates": int(counters["updates"]),
             "episodes_trained": int(counters["episodes"]), "cases": {}}
    for case in cases:
        t0 = time.monotonic()
        results, _ = evaluate_checkpoint(ckpt, test_geometries(case, episodes), workers=workers)
        summary = summarize(results)
        point["cases"][str(case)] = {"eta": summary["eta"], "G": summary["G"], "t_f": summary["t_f"],
                                     "success": [bool(r.success) for r in results],
                                     "seconds": time.monotonic() - t0}
    return point


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a training run folder (with checkpoints/)")
    ap.add_argument("--out", type=Path, required=True, help="the curve's JSON (read first: finished points are kept)")
    ap.add_argument("--cases", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--episodes", type=int, default=100, help="first N geometries of each test set")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--label", default=None, help="the arm's name in the study (default: the run folder's)")
    args = ap.parse_args(argv)
    done = {}
    if args.out.is_file():
        old = json.loads(args.out.read_text())
        if old.get("cases") == args.cases and old.get("episodes") == args.episodes:
            done = {p["checkpoint"]: p for p in old.get("points", [])}
    config = (args.run_dir / "config.yaml").read_text() if (args.run_dir / "config.yaml").is_file() else None

    def write(points: list[dict], emit: bool) -> dict:
        result = {"study": "checkpoint_curve", "run": str(args.run_dir), "label": args.label or args.run_dir.name,
                  "cases": args.cases, "episodes": args.episodes,
                  "curve": [{"minutes": round(p["minutes"], 2), "decisions": p["decisions"],
                             **{f"eta_case{c}": p["cases"][str(c)]["eta"] for c in args.cases}} for p in points]}
        if emit:
            return save_and_emit(args.out, result, points=points, config_yaml=config, machine=machine_info())
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({**result, "points": points, "config_yaml": config}, indent=1))
        return result

    points = []
    for ckpt in complete_checkpoints(args.run_dir):
        if ckpt.name not in done:
            try:
                done[ckpt.name] = evaluate_point(ckpt, args.cases, args.episodes, args.workers)
            except CheckpointError as err:  # pruned or torn while we read it: skip, say so
                print(f"skipped {ckpt}: {err}", file=sys.stderr)
                continue
            write([*points, done[ckpt.name]], emit=False)  # a cut run keeps every finished point
        points.append(done[ckpt.name])
    return write(points, emit=True)

if __name__ == "__main__":
    main()
