""""Learning is real": train the default multi-step DRQN for a wall-clock budget, then compare it
with the open-loop baseline on the first N geometries of test case 1.

    python studies/touch/learning_vs_open_loop.py --minutes 60 --episodes 100 --workers 2

Steps (each a documented command line):
  1. python -m velcro_rl.train train.max_minutes=<minutes> logger=csv hydra.run.dir=<out>/train [extra ...]
  2. python -m velcro_rl.evaluate checkpoint=<out>/train case=1 episodes=<N> workers=<W>
  3. python -m velcro_rl.evaluate agent=open_loop case=1 episodes=<N> workers=<W>
The last stdout line is a JSON object with both summaries and the wall times.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(args: list[str]) -> float:
    t0 = time.monotonic()
    print("+", " ".join(args), flush=True)
    subprocess.run([sys.executable, *args], cwd=ROOT, check=True)
    return time.monotonic() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=60.0, help="training wall-clock budget")
    parser.add_argument("--episodes", type=int, default=100, help="first N geometries of the test case")
    parser.add_argument("--case", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2, help="evaluation worker processes")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "learning_vs_open_loop")
    parser.add_argument("--skip-train", action="store_true", help="reuse <out>/train")
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides for the training run")
    a = parser.parse_args()
    out = a.out.resolve()
    train_dir = out / "train"
    times = {}
    if not a.skip_train:
        times["train_s"] = _run(["-m", "velcro_rl.train", f"train.max_minutes={a.minutes}", "logger=csv",
                                 f"hydra.run.dir={train_dir}", *a.overrides])
    agent_json = out / f"multistep_case{a.case}.json"
    baseline_json = out / f"open_loop_case{a.case}.json"
    common = [f"case={a.case}", f"episodes={a.episodes}", f"workers={a.workers}", "progress=false"]
    times["eval_agent_s"] = _run(["-m", "velcro_rl.evaluate", f"checkpoint={train_dir}", *common,
                                  f"output={agent_json}", f"hydra.run.dir={out / 'eval_agent'}"])
    times["eval_open_loop_s"] = _run(["-m", "velcro_rl.evaluate", "agent=open_loop", *common,
                                      f"output={baseline_json}", f"hydra.run.dir={out / 'eval_open_loop'}"])
    agent = json.loads(agent_json.read_text())
    base = json.loads(baseline_json.read_text())
    result = {
        "case": a.case,
        "episodes": a.episodes,
        "train_minutes_budget": a.minutes,
        "train_counters": agent.get("counters"),
        "multistep": agent["summary"],
        "open_loop": base["summary"],
        "beats_open_loop": (agent["summary"]["eta"] or 0.0) > (base["summary"]["eta"] or 0.0),
        **times,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
