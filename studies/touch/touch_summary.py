"""Every "touch matters" run in ``results/touch/`` in one table: what it changed, how long it trained,
and how the full and the no-force agents did on the case-2 test geometries they were evaluated on
(the first 100 in ``results/touch``; all 500 in ``results/touch/case2_500``). Where both agents of a
run ran the same geometries, the JSON's ``paired`` entry counts the strips both, only one, or neither
peeled, with McNemar's exact (sign) test on the strips only one peeled.

A run is named by its evaluation files, ``<name>_multistep_<obs>_case2.json`` (written by
``scripts/touch_pair.sh`` or by hand); its overrides are read from the matching soak record
``<name>_soak_<obs>.json`` where there is one (the train command that ``benchmarks/soak.py`` ran);
runs trained without it say ``-`` there (their commands are in docs/touch_experiments.md). Prints a
Markdown table; the LAST stdout line is JSON.

Usage::

    .venv/bin/python studies/touch/touch_summary.py                  # results/touch
    .venv/bin/python studies/touch/touch_summary.py --dir results/touch --out /tmp/touch_summary.json
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import sys
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, emit_json, save_and_emit, sign_test_p

EVAL_FILE = re.compile(r"^(?P<name>.+)_multistep_(?P<obs>full|no_force)_case2\.json$")
# the protocol's own settings, not a change: left out of the overrides column
_PROTOCOL_KEYS = ("logger", "train.progress", "train.total_frames", "train.max_minutes", "hydra.run.dir", "env",
                  "obs", "seed")


def overrides_of(soak_file: Path) -> str | None:
    """The train overrides of a soak record, without the protocol's own (env, obs, seed, budgets)."""
    if not soak_file.exists():
        return None
    command = json.loads(soak_file.read_text()).get("command", "")
    kept = []
    for token in command.split()[2:]:  # "-m velcro_rl.train ..."
        key = token.split("=", 1)[0].lstrip("+")
        if "=" in token and key not in _PROTOCOL_KEYS:
            kept.append(token)
    return " ".join(kept)


def paired_outcomes(full_episodes: list[dict], no_force_episodes: list[dict]) -> dict | None:
    """Both agents' outcomes geometry by geometry: how many strips both, only one, or neither peeled,
    and the exact two-sided sign test on the strips only one of them peeled (McNemar's exact test).
    None unless both evaluations ran the same geometries (same indices and geometry records)."""
    key = lambda e: (e.get("index"), json.dumps(e.get("geometry"), sort_keys=True))  # noqa: E731
    if not full_episodes or [key(e) for e in full_episodes] != [key(e) for e in no_force_episodes]:
        return None
    pairs = [(bool(a["success"]), bool(b["success"])) for a, b in zip(full_episodes, no_force_episodes)]
    full_only = sum(a and not b for a, b in pairs)
    no_force_only = sum(b and not a for a, b in pairs)
    return {"episodes": len(pairs), "both": sum(a and b for a, b in pairs), "full_only": full_only,
            "no_force_only": no_force_only, "neither": sum(not (a or b) for a, b in pairs),
            "sign_test_p": sign_test_p(full_only, no_force_only)}


def run_row(name: str, files: dict[str, Path], folder: Path) -> dict:
    """One run's figures: per observation set, decisions, minutes of training, success, G, lost holds."""
    row: dict = {"name": name}
    episodes: dict[str, list] = {}
    for obs, path in files.items():
        d = json.loads(path.read_text())
        episodes[obs] = d.get("episodes") or []
        counters, summary = d.get("counters") or {}, d["summary"]
        row[obs] = {
            "decisions": counters.get("frames"),
            "minutes": round(counters["train_seconds"] / 60.0, 1) if counters.get("train_seconds") else None,
            "success": summary["eta"],
            "G": summary["G"],
            "lost_hold": summary["lost_hold_rate"],
            "episodes": summary.get("episodes", len(episodes[obs]) or None),
        }
        seed = re.search(r"-s(\d+)$", d.get("exp_name") or "")  # the training run's seed, not the evaluation's
        row.setdefault("train_seed", int(seed[1]) if seed else None)
    # both agents of a pair run with the same overrides; the first soak record found tells them
    row["overrides"] = next((o for o in (overrides_of(folder / f"{name}_soak_{obs}.json") for obs in files)
                             if o is not None), None)
    if "full" in row and "no_force" in row:
        row["gap_points"] = round(100.0 * (row["full"]["success"] - row["no_force"]["success"]), 1)
        paired = paired_outcomes(episodes["full"], episodes["no_force"])
        if paired is not None:
            row["paired"] = paired
    return row


def collect(folder: Path) -> list[dict]:
    runs: dict[str, dict[str, Path]] = {}
    for path in sorted(folder.glob("*_multistep_*_case2.json")):
        match = EVAL_FILE.match(path.name)
        if match:
            runs.setdefault(match["name"], {})[match["obs"]] = path
    return [run_row(name, files, folder) for name, files in sorted(runs.items())]


def _cell(entry: dict | None) -> str:
    if entry is None:
        return "-"
    minutes = f", {entry['minutes']:g} min" if entry.get("minutes") else ""
    decisions = f"{entry['decisions']:,}" if entry.get("decisions") else "?"
    return f"{100 * entry['success']:.0f} % ({decisions}{minutes})"


def markdown(rows: list[dict]) -> str:
    lines = ["| run | seed | overrides | full: success (decisions, time) | no_force: success (decisions, time) | gap |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        overrides = r.get("overrides")
        overrides = "-" if overrides is None else (f"`{overrides}`" if overrides else "(defaults)")
        gap = f"{r['gap_points']:+.0f}" if "gap_points" in r else "-"
        seed = "-" if r.get("train_seed") is None else r["train_seed"]
        lines.append(f"| {r['name']} | {seed} | {overrides} | {_cell(r.get('full'))} | {_cell(r.get('no_force'))} | {gap} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=REPO / "results" / "touch")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    rows = collect(args.dir)
    if not rows:
        raise SystemExit(f"no <name>_multistep_<obs>_case2.json files in {args.dir}")
    print(markdown(rows))
    pairs = [r for r in rows if "gap_points" in r]
    result = {"benchmark": "touch_summary", "dir": str(args.dir), "runs": rows, "pairs": len(pairs)}
    if args.out:
        return save_and_emit(args.out, result)
    emit_json(result)
    return result


if __name__ == "__main__":
    main()
