"""Soak test of a training run: does memory creep, does throughput sag over a long run?

Starts ``python -m velcro_rl.train`` (the default experiment unless overridden: multi-step DRQN on
case 1 with asynchronous collection, so a main process and one collector worker), and every
``--interval`` seconds samples the resident memory (RSS, from /proc) of the main process and of its
child processes, and the decisions collected so far (the last step of the CSV log's
``train/epsilon``). Stops the run after ``--minutes`` or ``--frames`` decisions, whichever comes first,
with SIGINT (the run writes its final checkpoint and exits 130).

Reported (the LAST stdout line is JSON): every sample, the RSS growth from the sample nearest
``--settle-minutes`` to the end (percent; the target is at most 10 %), and decisions/s per interval
after the settling time (median, min, max, and max/min).

Usage::

    .venv/bin/python benchmarks/soak.py                          # 30 min, ~2 cores
    .venv/bin/python benchmarks/soak.py --minutes 2 --interval 10 --settle-minutes 0.5   # a quick look
    .venv/bin/python benchmarks/soak.py -- env=case2 obs=no_force  # train overrides after "--"
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, machine_info, save_and_emit, utc_now  # noqa: E402

PAGE_KB = os.sysconf("SC_PAGE_SIZE") // 1024


def rss_mb(pid: int) -> float:
    """Resident set size of one process in MB (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * PAGE_KB / 1024.0
    except (FileNotFoundError, ProcessLookupError, IndexError, ValueError):
        return 0.0


def children(pid: int) -> list[int]:
    """Direct and indirect child processes of ``pid`` (from /proc/<pid>/task/*/children)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*") if Path(f"/proc/{p}/task").exists() else []:
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except (OSError, ValueError):
                continue
            out.extend(kids)
            todo.extend(kids)
    return sorted(set(out))


def decisions_so_far(run_dir: Path) -> int:
    files = list((run_dir / "logs").rglob("train/epsilon.csv")) if (run_dir / "logs").exists() else []
    if not files:
        return 0
    rows = [r for r in files[0].read_text().splitlines() if r.count(",") == 1]
    try:
        return int(float(rows[-1].split(",")[0])) if rows else 0
    except ValueError:
        return 0


def summarize(samples: list[dict], settle_minutes: float) -> dict:
    """RSS growth after the settling time and decisions/s per interval after it."""
    after = [s for s in samples if s["minutes"] >= settle_minutes]
    if len(after) < 2:
        return {"rss_growth_after_settle_pct": None, "decisions_per_s": None}
    first, last = after[0], after[-1]
    rates = [
        (b["decisions"] - a["decisions"]) / max(1e-9, 60.0 * (b["minutes"] - a["minutes"]))
        for a, b in zip(after, after[1:])
    ]
    rates = [r for r in rates if r > 0] or [0.0]
    return {
        "settle_minutes": settle_minutes,
        "rss_total_mb_at_settle": round(first["rss_total_mb"], 1),
        "rss_total_mb_at_end": round(last["rss_total_mb"], 1),
        "rss_growth_after_settle_pct": round(100.0 * (last["rss_total_mb"] / first["rss_total_mb"] - 1.0), 2),
        "rss_main_growth_after_settle_pct": round(100.0 * (last["rss_main_mb"] / first["rss_main_mb"] - 1.0), 2),
        "decisions_per_s": {"median": round(statistics.median(rates), 2), "min": round(min(rates), 2),
                            "max": round(max(rates), 2), "max_over_min": round(max(rates) / max(1e-9, min(rates)), 2)},
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=100_000, help="stop after this many decisions")
    ap.add_argument("--interval", type=float, default=60.0, help="seconds between samples")
    ap.add_argument("--settle-minutes", type=float, default=10.0)
    ap.add_argument("--run-dir", type=Path, default=None, help="default: a temporary directory")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "soak" / "soak.json")
    ap.add_argument("overrides", nargs="*", help="train overrides (after --)")
    args = ap.parse_args(argv)

    # Stop early on SIGINT and SIGTERM alike (a background job starts with SIGINT ignored): the run is
    # then stopped with SIGINT, so it writes its final checkpoint, and the samples so far are reported.
    def _stop(signum, frame):
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _stop)
    run_dir = args.run_dir or Path(tempfile.mkdtemp(prefix="velcro-soak-"))
    cmd = [sys.executable, "-m", "velcro_rl.train", "logger=csv", "train.progress=false",
           f"train.total_frames={args.frames}", f"train.max_minutes={args.minutes + 5}",
           f"hydra.run.dir={run_dir}", *args.overrides]
    print("running:", " ".join(cmd), flush=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    # Taken now, not at the end: the run imports the code checked out at its start, and a commit made
    # while it runs must not be recorded as the one it ran.
    machine = machine_info()
    log_file = open(run_dir / "soak.log", "a")  # the run's own output
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log_file, stderr=subprocess.STDOUT, start_new_session=True)
    t0 = time.monotonic()
    samples: list[dict] = []
    try:
        while proc.poll() is None:
            minutes = (time.monotonic() - t0) / 60.0
            kids = children(proc.pid)
            sample = {"minutes": round(minutes, 3), "rss_main_mb": rss_mb(proc.pid),
                      "rss_children_mb": sum(rss_mb(k) for k in kids), "children": len(kids),
                      "decisions": decisions_so_far(run_dir)}
            sample["rss_total_mb"] = sample["rss_main_mb"] + sample["rss_children_mb"]
            samples.append(sample)
            print(f"{minutes:6.1f} min  RSS main {sample['rss_main_mb']:7.1f} MB  children "
                  f"{sample['rss_children_mb']:7.1f} MB  decisions {sample['decisions']}", flush=True)
            if minutes >= args.minutes or sample["decisions"] >= args.frames:
                break
            time.sleep(args.interval)
    except KeyboardInterrupt:
        print("interrupted: stopping the run (it writes its final checkpoint); the samples so far are kept",
              flush=True)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        log_file.close()
    result = {"benchmark": "soak", "command": " ".join(cmd[1:]), "run_dir": str(run_dir),
              "exit_status": proc.returncode, **summarize(samples, args.settle_minutes),
              "machine": machine, "ended_utc": utc_now()}
    return save_and_emit(args.out, result, samples=samples)


if __name__ == "__main__":
    main()
