"""Stopping a real training run the ways users and schedulers do, and resuming it.

For each scenario a fresh ``python -m velcro_rl.train`` (default experiment, real simulator,
asynchronous collection) is started in its own process group and, ``--after`` seconds later:

* ``sigint``: SIGINT to the whole process group (Ctrl-C in a terminal);
* ``sigterm``: SIGTERM to the whole process group (``kill -- -PGID``, a scheduler's pre-emption);
* ``kill_worker``: SIGKILL to the collector worker alone (a crash, the OOM killer).

Measured: seconds from the signal to the exit, the exit status (130 / 143 / 1), whether the final
checkpoint was written after the signal, whether a collector process outlived the run; then the
original command line plus ``resume=<run dir>`` is run for ``--resume-frames`` more decisions and the
counters it starts from (its ``resume`` event) are compared with the final checkpoint's.

The LAST stdout line is JSON with one entry per scenario. About 2 minutes per scenario on 2 cores.

Usage::

    .venv/bin/python benchmarks/clean_stop.py
    .venv/bin/python benchmarks/clean_stop.py --scenarios sigint --after 20 -- logger=none
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, machine_info, save_and_emit  # noqa: E402

from velcro_rl.training.logger import read_events  # noqa: E402

SCENARIOS = ("sigint", "sigterm", "kill_worker")
COUNTERS = ("frames", "episodes", "updates", "batches")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def scenario(name: str, after: float, resume_frames: int, overrides: list[str], workdir: Path) -> dict:
    run_dir = workdir / name
    cmd = [sys.executable, "-m", "velcro_rl.train", *overrides]
    log = open(workdir / f"{name}.log", "w")
    proc = subprocess.Popen([*cmd, f"hydra.run.dir={run_dir}"], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    time.sleep(after)
    workers = [p for e in read_events(run_dir) if e["event"] == "collector" for p in e["worker_pids"]]
    t_signal = time.time()
    if name == "sigint":
        os.killpg(proc.pid, signal.SIGINT)
    elif name == "sigterm":
        os.killpg(proc.pid, signal.SIGTERM)
    else:
        os.kill(workers[0], signal.SIGKILL)
    try:
        code = proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        code = "hung (killed after 120 s)"
    exit_s = time.time() - t_signal
    log.close()
    time.sleep(1.0)
    row = {"scenario": name, "signal_after_s": after, "exit_status": code, "exit_after_signal_s": round(exit_s, 2),
           "workers_left_alive": [p for p in workers if _alive(p)]}
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    row["stop_reason"] = summary.get("stop_reason")
    ckpts = sorted((run_dir / "checkpoints").glob("step_*/manifest.json"))
    if ckpts:
        manifest = json.loads(ckpts[-1].read_text())
        row["final_checkpoint_after_signal"] = manifest["time"] > t_signal
        row["final_checkpoint_frames"] = manifest["step"]
    final = {k: summary.get("counters", {}).get(k) for k in COUNTERS}
    row["final_counters"] = final
    # the original command line plus resume=
    frames = final["frames"] or 0
    t0 = time.monotonic()
    out = subprocess.run([*cmd, f"hydra.run.dir={workdir / (name + '_resume_hydra')}", f"resume={run_dir}",
                          f"train.total_frames={frames + resume_frames}"],
                         cwd=REPO, capture_output=True, text=True, timeout=900)
    row["resume_exit_status"] = out.returncode
    row["resume_seconds"] = round(time.monotonic() - t0, 1)
    resumed = [e for e in read_events(run_dir) if e["event"] == "resume"]
    row["resume_counters"] = {k: resumed[-1].get(k) for k in COUNTERS} if resumed else None
    row["resume_continues_exactly"] = bool(resumed) and row["resume_counters"] == final
    after_resume = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    row["frames_after_resume"] = after_resume.get("counters", {}).get("frames")
    if out.returncode != 0:
        row["resume_stderr_tail"] = out.stderr[-2000:]
    print(json.dumps(row), flush=True)
    return row


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--after", type=float, default=40.0, help="seconds from the start to the signal")
    ap.add_argument("--resume-frames", type=int, default=100)
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "clean_stop" / "clean_stop.json")
    ap.add_argument("overrides", nargs="*", help="train overrides (after --); default: the default experiment")
    args = ap.parse_args(argv)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="velcro-clean-stop-"))
    workdir.mkdir(parents=True, exist_ok=True)
    overrides = ["train.progress=false", *args.overrides]
    rows = [scenario(s, args.after, args.resume_frames, overrides, workdir) for s in args.scenarios.split(",")]
    result = {"benchmark": "clean_stop", "overrides": overrides, "workdir": str(workdir),
              "scenarios": {r["scenario"]: r for r in rows}, "machine": machine_info()}
    return save_and_emit(args.out, result)


if __name__ == "__main__":
    main()
