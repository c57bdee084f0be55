"""The paper's Table I (method x test case: eta, t_f, G) and Table II (tau), in Markdown and LaTeX,
our numbers beside the paper's."""

from __future__ import annotations

from velcro_rl.reporting import paper
from velcro_rl.reporting.inputs import CASES


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _num(x, digits=1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table1_rows(agg: dict) -> list[tuple[str, dict[int, dict | None], dict[int, tuple] | None]]:
    """Rows of Table I in the paper's order (then any other method): label, ours per case, paper's."""
    methods = [m for m in paper.METHOD_NAMES]
    ours = {m for (m, tau, _case) in agg if tau in (None, 8) or m.startswith(("singlestep", "reactive"))}
    methods += sorted(ours - set(methods))
    rows = []
    for m in methods:
        cells = {}
        for case in CASES:
            hit = [v for (mm, tau, c), v in agg.items() if mm == m and c == case
                   and (tau in (None, 8) or m.startswith(("singlestep", "reactive")))]
            cells[case] = hit[0] if hit else None
        if any(cells.values()):
            rows.append((paper.method_name(m), cells, paper.TABLE1.get(m)))
    return rows


def table1_markdown(agg: dict) -> str:
    head = "| method | " + " | ".join(f"T{c} eta | T{c} t_f | T{c} G" for c in CASES) + " |"
    lines = [head, "|---|" + "---|---|---|" * len(CASES)]
    for label, cells, ref in table1_rows(agg):
        parts = []
        for c in CASES:
            v, p = cells[c], (ref or {}).get(c)
            if v is None:
                parts += ["-", "-", "-"]
                continue
            runs = f" [{v['runs']} runs]" if v["runs"] > 1 else ""
            parts += [f"{_pct(v['eta'])}{runs}" + (f" ({_pct(p[0])})" if p else ""),
                      _num(v["t_f"]) + (f" ({p[1]:g})" if p else ""),
                      _num(v["G"]) + (f" ({p[2]:g})" if p else "")]
        lines.append(f"| {label} | " + " | ".join(parts) + " |")
    return "\n".join(lines) + "\n\nOurs (the paper's in brackets); t_f over successful episodes.\n"


def table1_latex(agg: dict) -> str:
    cols = "l" + "rrr" * len(CASES)
    lines = [r"\begin{tabular}{" + cols + "}", r"\toprule",
             " & " + " & ".join(rf"\multicolumn{{3}}{{c}}{{Test case {c}}}" for c in CASES) + r" \\",
             "Method & " + " & ".join([r"$\eta$ & $t_f$ & $G$"] * len(CASES)) + r" \\", r"\midrule"]
    for label, cells, _ref in table1_rows(agg):
        parts = []
        for c in CASES:
            v = cells[c]
            parts += ["--"] * 3 if v is None else [_pct(v["eta"]).replace(" %", r"\%"), _num(v["t_f"]), _num(v["G"])]
        lines.append(label.replace("_", r"\_") + " & " + " & ".join(parts) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def table2_cells(agg: dict) -> dict[int, dict[int, float | None]]:
    """tau -> case -> success of the multi-step DRQN (tau 1: the single-step agent with full obs)."""
    cells: dict[int, dict[int, float | None]] = {}
    for tau in (1, 2, 4, 8):
        for case in CASES:
            hit = agg.get(("multistep/full", tau, case)) or (agg.get(("singlestep/full", 1, case)) if tau == 1 else None)
            cells.setdefault(tau, {})[case] = None if hit is None else hit["eta"]
    return cells


def table2_markdown(agg: dict) -> str:
    cells = table2_cells(agg)
    lines = ["| tau | " + " | ".join(f"T{c} eta" for c in CASES) + " |", "|---|" + "---|" * len(CASES)]
    for tau, row in cells.items():
        lines.append(f"| {tau} | " + " | ".join(f"{_pct(row[c])} ({_pct(paper.TABLE2[tau][c])})" for c in CASES) + " |")
    return "\n".join(lines) + "\n\nOurs (the paper's in brackets).\n"


def table2_latex(agg: dict) -> str:
    cells = table2_cells(agg)
    lines = [r"\begin{tabular}{l" + "r" * len(CASES) + "}", r"\toprule",
             r"$\tau$ & " + " & ".join(f"Test case {c}" for c in CASES) + r" \\", r"\midrule"]
    for tau, row in cells.items():
        lines.append(f"{tau} & " + " & ".join("--" if row[c] is None else _pct(row[c]).replace(" %", r"\%")
                                                for c in CASES) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def checkpoint_curve_markdown(curves: list[dict]) -> str:
    """One row per checkpoint of every run (grouped by arm): training minutes, decisions, and the
    greedy test success on each case it was evaluated on."""
    cases = sorted({c for curve in curves for c in curve["cases"]})
    head = "| arm | run | minutes | decisions | " + " | ".join(f"case {c}" for c in cases) + " |"
    lines = [head, "|---|---|---|---|" + "---|" * len(cases)]
    for curve in sorted(curves, key=lambda c: (c["arm"], c["label"])):
        for point in curve["curve"]:
            cells = [_pct(point.get(f"eta_case{c}")) for c in cases]
            lines.append(f"| {curve['arm']} | {curve['label']} | {point['minutes']:.1f} | {point['decisions']} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
