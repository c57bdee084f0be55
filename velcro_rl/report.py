"""Report application: evaluation results and training runs -> the paper's tables and figures.

    python -m velcro_rl.report RESULTS... [--out report/] [--readme README.md]

``RESULTS`` are evaluation JSON files written by ``python -m velcro_rl.evaluate``, training run
directories (with ``config.yaml`` and CSV logs), or folders holding either (searched recursively).
Writes into ``--out``:

* ``table1.md`` / ``table1.tex``: method x test case (success ``eta``, finish time ``t_f``, return ``G``),
  the paper's numbers beside ours; learned methods at tau = 8;
* ``table2.md`` / ``table2.tex``: the multi-step DRQN's success per tau (tau 1 = the single-step agent);
* ``fig5.png``: 100 % stacked bars of the peeled fraction (5 bins) per method and case;
* ``training_curves.png``: training success and return against episodes and wall time, mean and range
  over runs of the same configuration (seeds);
* ``index.md`` linking everything, and ``report.json`` with the numbers.

With ``--readme FILE`` the block of ``FILE`` between the ``velcro-report:begin`` / ``velcro-report:end``
comment lines is replaced by Table I and the figures: the project's README is generated this way.

Several evaluations of one method and case (e.g. seeds) are averaged; the cell says how many.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from velcro_rl.reporting.figures import read_run_curves
from velcro_rl.reporting.inputs import (
    aggregate,
    evaluation_key,
    find_inputs,
    latest_per_run,
)
from velcro_rl.reporting.report import (
    README_BEGIN,
    README_END,
    build_report,
    update_readme,
)
from velcro_rl.reporting.tables import table1_markdown, table2_markdown

__all__ = ["README_BEGIN", "README_END", "aggregate", "build_report", "evaluation_key", "find_inputs",
           "latest_per_run", "main", "read_run_curves", "table1_markdown", "table2_markdown", "update_readme"]


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (``velcro-report``)."""
    ap = argparse.ArgumentParser(prog="python -m velcro_rl.report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="evaluation JSON files, training run folders, or folders of them")
    ap.add_argument("--out", default="report", help="output folder (default: report/)")
    ap.add_argument("--readme", default=None,
                    help="also rewrite the marked block of this Markdown file (the project's README.md) with Table I "
                         "and the figures")
    args = ap.parse_args(argv)
    try:
        report = build_report(args.results, args.out)
        if args.readme is not None:
            update_readme(args.readme, report)
    except (FileNotFoundError, ValueError) as err:
        print(f"velcro_rl.report: {err}", file=sys.stderr)
        return 2
    print(json.dumps({k: report[k] for k in ("out", "evaluations", "runs")} | {"written": sorted(report["written"])}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
