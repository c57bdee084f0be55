"""Every command the README gives still works: its scripts exist, its apps' command lines compose.

The README's ```bash blocks are read line by line (comments and blank lines skipped). A Hydra app's
command line (``python -m velcro_rl.train|evaluate|baselines.train_estimator``, directly or through
``bash scripts/run.sh``) is composed with its overrides (each value of a ``-m`` sweep in turn) and its
config checked as the app checks it; a script (``python studies/...``, ``benchmarks/``, ``examples/``)
must exist and answer ``--help``; ``python -m velcro_rl.report`` must answer ``--help``. The README's
two smallest jobs run for real in ``test_wheel.py`` and ``test_train_cli.py``.
"""

from __future__ import annotations

import itertools
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import velcro_rl.baselines.train_estimator  # noqa: F401 - registers estimator_schema
import velcro_rl.evaluation.config  # noqa: F401 - registers evaluate_schema
import velcro_rl.training.config  # noqa: F401 - registers train_schema
from velcro_rl.training.config import validate_train_config

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
HYDRA_APPS = {"velcro_rl.train": "train", "velcro_rl.evaluate": "evaluate",
              "velcro_rl.baselines.train_estimator": "estimator"}
RUN_SH_JOBS = {"train": "velcro_rl.train", "evaluate": "velcro_rl.evaluate"}


def readme_commands(text: str) -> list[str]:
    """The command lines of the ```bash blocks of ``text`` (continuation lines joined)."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        joined = block.replace("\\\n", " ")
        for line in joined.splitlines():
            line = line.split(" #", 1)[0].strip() if not line.lstrip().startswith("#") else ""
            if line:
                commands.append(line)
    return commands


def _argv(command: str) -> list[str]:
    """The command's words after environment assignments (``MUJOCO_GL=egl python ...``); a placeholder
    such as ``<run dir>`` stands for one word."""
    words = shlex.split(re.sub(r"<[^<>]*>", "PLACEHOLDER", command))
    while words and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", words[0]):
        words = words[1:]
    return words


def classify(command: str) -> tuple[str, str, list[str]]:
    """``(kind, target, args)``: kind is ``hydra`` (target: config name), ``script`` (target: path),
    ``report``, ``setup`` (the quickstart's ``bash scripts/run.sh test``) or ``other``."""
    words = _argv(command)
    if words[:2] == ["bash", "scripts/run.sh"]:
        job = words[2] if len(words) > 2 else "train"
        if job in RUN_SH_JOBS:
            return "hydra", HYDRA_APPS[RUN_SH_JOBS[job]], words[3:]
        if job == "python":
            return classify(" ".join(shlex.quote(w) for w in ["python", *words[3:]]))
        return "setup", job, words[3:]
    if words and re.fullmatch(r"(\.venv/bin/)?python3?", words[0]):
        if words[1:2] == ["-m"]:
            module = words[2]
            if module in HYDRA_APPS:
                return "hydra", HYDRA_APPS[module], words[3:]
            if module == "velcro_rl.report":
                return "report", module, words[3:]
            return "other", module, words[3:]
        return "script", words[1], words[2:]
    return "other", words[0] if words else "", words[1:]


def sweep_points(args: list[str]) -> list[list[str]]:
    """The override lists of a command line: ``-m a=x,y b=z`` -> ``[[a=x, b=z], [a=y, b=z]]``."""
    multirun = "-m" in args or "--multirun" in args
    overrides = [a for a in args if a not in ("-m", "--multirun") and "=" in a]
    if not multirun:
        return [overrides]
    choices = []
    for item in overrides:
        key, _, value = item.partition("=")
        is_list = value.startswith("[")
        choices.append([f"{key}={v}" for v in value.split(",")] if "," in value and not is_list else [item])
    return [list(point) for point in itertools.product(*choices)]


COMMANDS = readme_commands(README.read_text())


def test_the_readme_gives_commands():
    kinds = {classify(c)[0] for c in COMMANDS}
    assert {"hydra", "setup"} <= kinds, kinds
    assert "bash scripts/run.sh train" in COMMANDS and "bash scripts/run.sh test" in COMMANDS, "the quickstart"


@pytest.mark.parametrize("command", [c for c in COMMANDS if classify(c)[0] == "hydra"])
def test_app_command_composes(command):
    _, config, args = classify(command)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        for overrides in sweep_points(args):
            resume = [o for o in overrides if o.startswith("resume=")]
            cfg = compose(config, overrides=[o for o in overrides if not o.startswith("hydra.")])
            if config == "train" and not resume:
                validate_train_config(cfg)
            for path_key in ("checkpoint", "geometries"):
                value = cfg.get(path_key) if path_key in cfg else None
                if isinstance(value, str) and value.startswith("pretrained/"):
                    assert (ROOT / value).exists(), f"{command}: {value} does not exist"


@pytest.mark.parametrize("command", [c for c in COMMANDS if classify(c)[0] in ("script", "report")])
def test_script_command_runs(command):
    kind, target, _ = classify(command)
    argv = [sys.executable, "-m", target] if kind == "report" else [sys.executable, str(ROOT / target)]
    if kind == "script":
        assert (ROOT / target).is_file(), f"{command}: {target} does not exist"
    out = subprocess.run([*argv, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"{command}: --help failed\n{out.stderr[-2000:]}"


def test_the_reader_fails_on_a_broken_command(tmp_path):
    """The parser sees a wrong group option and a missing script (the checks above are not vacuous)."""
    text = "```bash\npython -m velcro_rl.train agent=nonexistent\npython studies/nope.py --x 1\n```\n"
    commands = readme_commands(text)
    assert [classify(c)[0] for c in commands] == ["hydra", "script"]
    with pytest.raises(Exception):
        test_app_command_composes(commands[0])
    with pytest.raises(AssertionError, match="does not exist"):
        test_script_command_runs(commands[1])
