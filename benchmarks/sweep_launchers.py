"""Hydra launchers side by side: the same two-job sweep in series, with joblib, and with submitit_local.

Runs ``python -m velcro_rl.train -m experiment=smoke agent=reactive,singlestep hydra/launcher=<L>`` for
``L`` in ``basic`` (Hydra's default: one job after the other), ``joblib`` (local parallel processes)
and ``submitit_local`` (the Slurm code path, run locally by submitit), each into its own sweep folder,
and reports wall time, the jobs' exit status (every job must write its final checkpoint and
``summary.json``) and, for submitit, where its logs are. The LAST stdout line is JSON.

Usage::

    .venv/bin/python benchmarks/sweep_launchers.py                 # all three, ~10 minutes on 2 cores
    .venv/bin/python benchmarks/sweep_launchers.py --launchers basic,joblib
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, machine_info, save_and_emit  # noqa: E402

SWEEP = ["experiment=smoke", "agent=reactive,singlestep"]


def run_sweep(launcher: str, root: Path, extra: list[str]) -> dict:
    """One multirun with ``launcher``; returns its timing and what each job left behind."""
    sweep_dir = root / launcher
    cmd = [sys.executable, "-m", "velcro_rl.train", "-m", *SWEEP, *extra, f"hydra.sweep.dir={sweep_dir}"]
    if launcher != "basic":
        cmd.append(f"hydra/launcher={launcher}")
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - start
    jobs = sorted(p.parent for p in sweep_dir.rglob("summary.json"))
    row = {"launcher": launcher, "wall_s": wall, "returncode": proc.returncode, "jobs_with_summary": len(jobs),
           "command": " ".join(["python", "-m", "velcro_rl.train", "-m", *SWEEP, *extra]
                               + ([f"hydra/launcher={launcher}"] if launcher != "basic" else []))}
    if launcher == "submitit_local":
        logs = sorted((sweep_dir / ".submitit").rglob("*_log.out"))
        row["submitit_logs"] = [str(p.relative_to(sweep_dir)) for p in logs]
    if proc.returncode != 0:
        row["stderr_tail"] = proc.stderr[-2000:]
    return row


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--launchers", default="basic,joblib,submitit_local")
    ap.add_argument("--repeats", type=int, default=3, help="rounds of all launchers (medians reported)")
    ap.add_argument("--root", type=Path, default=None, help="sweep folders (default: a temporary folder)")
    ap.add_argument("--extra", nargs="*", default=[], help="more overrides for every job, e.g. logger=csv")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "sweep_launchers.json")
    args = ap.parse_args(argv)
    root = args.root or Path(tempfile.mkdtemp(prefix="velcro_sweeps_"))
    rows = []
    launchers = args.launchers.split(",")
    for repeat in range(args.repeats):  # interleaved, so a noisy minute hits every launcher alike
        for launcher in launchers:
            rows.append({"repeat": repeat, **run_sweep(launcher, root / f"r{repeat}", args.extra)})
            r = rows[-1]
            print(f"{launcher:<16} {r['wall_s']:7.1f} s  exit {r['returncode']}  "
                  f"jobs done {r['jobs_with_summary']}/2", flush=True)
    median = {name: statistics.median(r["wall_s"] for r in rows if r["launcher"] == name) for name in launchers}
    result = {"benchmark": "sweep_launchers", "sweep": SWEEP, "extra": args.extra, "root": str(root),
              "repeats": args.repeats, "median_wall_s": median,
              "all_jobs_done": all(r["returncode"] == 0 and r["jobs_with_summary"] == 2 for r in rows),
              "runs": rows, "machine": machine_info()}
    if "basic" in median and "joblib" in median:
        result["joblib_over_series"] = median["joblib"] / median["basic"]
    return save_and_emit(args.out, result)


if __name__ == "__main__":
    main()
