"""The simulator's speed at two git revisions, measured side by side in one run.

A speed change can only be judged against the code before it on the same machine at the same time:
these hosts are shared and their speed drifts by tens of percent within an hour. This script checks
out ``--base`` (default ``HEAD~1``) into a temporary git worktree and runs ``benchmarks/sim_speed.py``
of each tree in turn (base, this tree, base, this tree, ...), each run in its own process with the
tree first on ``PYTHONPATH``, so both compile and cache their own kernels. A ``--quick`` run of each
tree first compiles the kernels (numba's cache is per source tree), so no timed run pays for it.

Printed: per case, each run's median wall time per action, the medians over the runs of each tree
and their ratio (this tree / base); the LAST stdout line is one JSON object with the same figures,
both revisions and ``machine_info``. ``--out-dir`` keeps every run's full sim_speed output
(``<prefix>_{base,head}_<run>.txt``).

Usage::

    .venv/bin/python benchmarks/speed_side_by_side.py --policy geom_greedy --runs 3
    .venv/bin/python benchmarks/speed_side_by_side.py --base 91a506a --policy random --out-dir results/speed
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, emit_json, machine_info  # noqa: E402


def _git(*args: str, cwd: Path = REPO) -> str:
    proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"git {' '.join(args)} failed: {proc.stderr.strip()}")
    return proc.stdout.strip()


def run_sim_speed(tree: Path, args: list[str]) -> tuple[dict, str]:
    """One ``sim_speed.py`` run of ``tree`` in its own process; its JSON result and full stdout."""
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, str(tree / "benchmarks" / "sim_speed.py"), *args], cwd=tree, env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"sim_speed.py of {tree} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stdout


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", default="HEAD~1", help="git revision to compare this tree against [HEAD~1]")
    p.add_argument("--runs", type=int, default=3, help="timed runs of each tree, alternating [3]")
    p.add_argument("--policy", choices=("random", "geom_greedy"), default="geom_greedy")
    p.add_argument("--cases", default="1,2,3")
    p.add_argument("--actions", type=int, default=None, help="timed actions per case and repeat (sim_speed's)")
    p.add_argument("--out-dir", type=Path, default=None, help="keep each run's sim_speed output here")
    p.add_argument("--prefix", default="side_by_side", help="file name prefix in --out-dir")
    p.add_argument("--quick", action="store_true", help="one tiny run of each tree (smoke test)")
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error("--runs must be at least 1")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    base_commit = _git("rev-parse", "--short", args.base)
    head_commit = _git("rev-parse", "--short", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    timed = ["--policy", args.policy, "--cases", args.cases]
    if args.actions is not None:
        timed += ["--actions", str(args.actions)]
    if args.quick:
        timed += ["--quick"]
    machine = machine_info()
    print(f"sim_speed side by side: base {base_commit} against this tree ({head_commit}{', dirty' if dirty else ''}), "
          f"{args.policy} policy, {args.runs} alternating runs each, load avg {machine.get('load_avg_1min')}")
    per_run = {"base": [], "head": []}
    with tempfile.TemporaryDirectory(prefix="velcro_side_by_side_") as tmp:
        base_tree = Path(tmp) / "base"
        _git("worktree", "add", "--detach", str(base_tree), args.base)
        try:
            trees = {"base": base_tree, "head": REPO}
            if not args.quick:
                for tree in trees.values():  # compile and cache each tree's kernels before timing
                    run_sim_speed(tree, ["--quick", "--policy", args.policy])
            for run in range(1, args.runs + 1):
                for label, tree in trees.items():
                    result, stdout = run_sim_speed(tree, timed)
                    per_run[label].append({case: r["action_ms"] for case, r in result["cases"].items()})
                    if args.out_dir is not None:
                        args.out_dir.mkdir(parents=True, exist_ok=True)
                        (args.out_dir / f"{args.prefix}_{label}_{run}.txt").write_text(stdout)
                    print(f"  run {run} {label:4s} " + "  ".join(f"{case} {ms:6.2f} ms" for case, ms in
                                                              per_run[label][-1].items()))
        finally:
            _git("worktree", "remove", "--force", str(base_tree))
    cases = list(per_run["head"][0])
    summary = {}
    print("\nmedian ms per action over the runs (this tree / base):")
    for case in cases:
        base_ms = float(np.median([r[case] for r in per_run["base"]]))
        head_ms = float(np.median([r[case] for r in per_run["head"]]))
        ratios = [h[case] / b[case] for b, h in zip(per_run["base"], per_run["head"])]
        summary[case] = {"base_ms": base_ms, "head_ms": head_ms, "ratio": head_ms / base_ms,
                         "ratio_per_run": ratios}
        print(f"  {case}: base {base_ms:6.2f}  this tree {head_ms:6.2f}  ratio {head_ms / base_ms:.3f} "
              f"(per run {min(ratios):.3f}-{max(ratios):.3f})")
    out = {"benchmark": "speed_side_by_side", "policy": args.policy, "runs": args.runs, "quick": args.quick,
           "base_commit": base_commit, "head_commit": head_commit, "head_dirty": dirty, "per_run_action_ms": per_run,
           "cases": summary, "machine": machine}
    emit_json(out)
    return out


if __name__ == "__main__":
    main()
