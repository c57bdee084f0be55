"""Greedy test success split by surface kind (flat / cylinder) on test case 3, per checkpoint.

Case 3 (the training distribution's own) mixes flat and cylindrical surfaces; a single success
figure hides which of the two an agent fails on. Reads `studies/learning/checkpoint_curve.py`
results (every checkpoint's per-episode successes) and evaluation JSONs of the evaluate app (for
baselines and shipped agents), and pairs each episode with its geometry in `test_set(3)`.

    python studies/learning/by_kind.py results/learning/default_s0.json results/baselines/tactile_greedy_case3.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _kinds(n: int) -> list[str]:
    from velcro_rl.envs import test_set

    return [g.kind for g in test_set(3)[:n]]


def split(successes: list[bool], kinds: list[str]) -> dict[str, tuple[int, int]]:
    """``{kind: (peeled, episodes)}`` over the first ``len(successes)`` geometries of case 3."""
    if len(successes) > len(kinds):
        raise ValueError(f"{len(successes)} episodes but only {len(kinds)} case-3 geometries were read")
    out: dict[str, tuple[int, int]] = {}
    for ok, kind in zip(successes, kinds):
        peeled, total = out.get(kind, (0, 0))
        out[kind] = (peeled + bool(ok), total + 1)
    return out


def rows(path: Path, kinds: list[str]) -> list[dict]:
    """One row per checkpoint (a checkpoint-curve file) or one row (an evaluation file of case 3)."""
    data = json.loads(path.read_text())
    if "points" in data:  # checkpoint_curve.py
        return [{"file": path.name, "minutes": round(p["minutes"], 1), "decisions": p["decisions"],
                 **split(p["cases"]["3"]["success"], kinds)} for p in data["points"]]
    if data.get("case") != 3:
        raise ValueError(f"{path}: an evaluation of case {data.get('case')}, not case 3")
    episodes = sorted(data["episodes"], key=lambda e: e["index"])[: len(kinds)]
    for e in episodes:  # the evaluation's own record of each geometry must agree with the test set's
        if e["geometry"]["kind"] != kinds[e["index"]]:
            raise ValueError(f"{path}: episode {e['index']} is a {e['geometry']['kind']}, the test set's a "
                             f"{kinds[e['index']]}")
    return [{"file": path.name, "minutes": None, "decisions": None,
             **split([e["success"] for e in episodes], kinds[: len(episodes)])}]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=100, help="the first N geometries of case 3")
    args = ap.parse_args(argv)
    kinds = _kinds(args.episodes)
    print("| file | minutes | decisions | flat | cylinder |")
    print("|---|---|---|---|---|")
    for path in args.files:
        for r in rows(path, kinds):
            cells = [f"{r[k][0]} / {r[k][1]} ({100 * r[k][0] / r[k][1]:.0f} %)" if k in r else "-"
                     for k in ("flat", "cylinder")]
            print(f"| {r['file']} | {r['minutes'] or '-'} | {r['decisions'] or '-'} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
