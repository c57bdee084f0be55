"""Two recipes at equal wall-clock: the learning study's arms compared checkpoint by checkpoint.

Reads the curves of ``studies/learning/checkpoint_curve.py`` (default: every ``results/learning/*.json``
curve), pairs each run of one arm with the run of the other arm of the same seed, and at each
checkpoint index (the 15-minute marks: equal training minutes) compares their greedy success on every
case episode by episode (the same test geometries): both, only A, only B, neither, and McNemar's exact
test. Also each arm's mean over its seeds at every mark.

    python studies/learning/compare_arms.py base upb18 [--dir results/learning] [--out FILE]

The LAST stdout line is the comparison as JSON.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, emit_json, save_and_emit, sign_test_p  # noqa: E402


def load_curves(folder: Path) -> dict[tuple[str, int], dict]:
    """``{(arm, seed): curve}`` of the checkpoint curves in ``folder`` (labels ``<arm>_s<seed>``)."""
    out = {}
    for f in sorted(folder.glob("*.json")):
        data = json.loads(f.read_text())
        match = re.fullmatch(r"(.+)_s(\d+)", str(data.get("label", ""))) if data.get("study") == "checkpoint_curve" else None
        if match:
            out[(match.group(1), int(match.group(2)))] = data
    return out


def compare(a: dict, b: dict) -> list[dict]:
    """Per checkpoint index and case: both runs' success, minutes, decisions and the paired counts."""
    rows = []
    for i, (pa, pb) in enumerate(zip(a["points"], b["points"])):
        for case in sorted(set(pa["cases"]) & set(pb["cases"])):
            sa, sb = pa["cases"][case]["success"], pb["cases"][case]["success"]
            if len(sa) != len(sb):
                continue
            a_only = sum(x and not y for x, y in zip(sa, sb))
            b_only = sum(y and not x for x, y in zip(sa, sb))
            rows.append({"mark": i, "case": int(case), "episodes": len(sa),
                         "minutes": [round(pa["minutes"], 1), round(pb["minutes"], 1)],
                         "decisions": [pa["decisions"], pb["decisions"]],
                         "eta": [pa["cases"][case]["eta"], pb["cases"][case]["eta"]],
                         "both": sum(x and y for x, y in zip(sa, sb)), "a_only": a_only, "b_only": b_only,
                         "neither": sum(not (x or y) for x, y in zip(sa, sb)), "sign_test_p": sign_test_p(a_only, b_only)})
    return rows


def markdown(arm_a: str, arm_b: str, by_seed: dict[int, list[dict]]) -> str:
    lines = [f"| seed | mark | case | minutes ({arm_a} / {arm_b}) | decisions | {arm_a} | {arm_b} | only {arm_a} / only {arm_b} | p |",
             "|---|---|---|---|---|---|---|---|---|"]
    for seed, rows in sorted(by_seed.items()):
        for r in rows:
            lines.append(f"| {seed} | {r['mark']} | {r['case']} | {r['minutes'][0]} / {r['minutes'][1]} | "
                         f"{r['decisions'][0]} / {r['decisions'][1]} | {100 * r['eta'][0]:.0f} % | {100 * r['eta'][1]:.0f} % | "
                         f"{r['a_only']} / {r['b_only']} | {r['sign_test_p']:.2g} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("arm_a")
    ap.add_argument("arm_b")
    ap.add_argument("--dir", type=Path, default=REPO / "results" / "learning")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    curves = load_curves(args.dir)
    seeds = sorted({s for arm, s in curves if arm == args.arm_a} & {s for arm, s in curves if arm == args.arm_b})
    if not seeds:
        raise SystemExit(f"no seed has curves of both {args.arm_a!r} and {args.arm_b!r} in {args.dir}")
    by_seed = {s: compare(curves[(args.arm_a, s)], curves[(args.arm_b, s)]) for s in seeds}
    print(markdown(args.arm_a, args.arm_b, by_seed))
    result = {"study": "compare_arms", "arms": [args.arm_a, args.arm_b], "seeds": seeds,
              "rows": {str(s): rows for s, rows in by_seed.items()}}
    return save_and_emit(args.out, result) if args.out else (emit_json(result) or result)


if __name__ == "__main__":
    main()
