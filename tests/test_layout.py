"""The package's shape: stages that import only downward, a small root, modules a reader can hold.

Stages, from the bottom of the data path to the top (docs/architecture.md):
utils < envs < modules < objectives < baselines < audio < robot < evaluation < training < reporting < the root
apps.
A module may import its own stage and any stage below it, never one above (imports inside functions
count too).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "velcro_rl"
STAGES = ["utils", "envs", "modules", "objectives", "baselines", "audio", "robot", "evaluation", "training", "reporting",
          "<root>"]
MAX_ROOT_MODULES = 8
MAX_MODULE_LINES = 600


def _stage(module: str) -> str:
    """``velcro_rl.training.trainer`` -> ``training``; a root module (``velcro_rl.train``) -> ``<root>``."""
    parts = module.split(".")
    if len(parts) >= 2 and (PACKAGE / parts[1]).is_dir():
        return parts[1]
    return "<root>"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """``(line, imported velcro_rl module)`` of every import statement in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("velcro_rl")]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("velcro_rl") and node.level == 0:
            if node.module == "velcro_rl":  # from velcro_rl import envs, train
                found += [(node.lineno, f"velcro_rl.{a.name}") for a in node.names]
            else:
                found.append((node.lineno, node.module))
    return found


def test_no_import_runs_back_up_the_stages():
    rank = {s: i for i, s in enumerate(STAGES)}
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        here = _stage(_module_name(path))
        for line, target in _imports(path):
            there = _stage(target)
            if target == "velcro_rl" or target.startswith("velcro_rl._"):
                continue  # the package itself (its __init__ orders the GL libraries) and private helpers
            if rank[there] > rank[here]:
                wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({here}) imports {target} ({there})")
    assert not wrong, "imports from a lower stage to a higher one:\n" + "\n".join(wrong)


def test_every_package_is_a_stage():
    packages = sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists())
    assert set(packages) <= set(STAGES), f"packages without a stage: {set(packages) - set(STAGES)}"


def test_the_root_holds_a_handful_of_modules():
    root = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(root) <= MAX_ROOT_MODULES, root


def test_no_module_is_over_600_lines():
    long = {str(p.relative_to(PACKAGE.parent)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, long


def test_the_stage_rule_is_checked_on_a_wrong_import(tmp_path):
    """The checker itself sees an upward import (an envs module importing training)."""
    bad = PACKAGE / "envs" / "_layout_probe.py"
    bad.write_text("def f():\n    from velcro_rl.training import trainer\n")
    try:
        try:
            test_no_import_runs_back_up_the_stages()
        except AssertionError as err:
            assert "_layout_probe.py:2 (envs) imports velcro_rl.training" in str(err)
        else:
            raise AssertionError("an upward import went unnoticed")
    finally:
        bad.unlink()
