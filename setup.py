"""Ships the top-level ``conf/`` (Hydra configs) and ``pretrained/`` (shipped models) inside the wheel.

The repository keeps both at the top level (the project's fixed shape); a built wheel carries them as
``velcro_rl/conf`` and ``velcro_rl/pretrained``, where :mod:`velcro_rl.utils.resources` finds them.
Everything else about the build is in ``pyproject.toml``.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DATA_DIRS = ("conf", "pretrained")


class BuildWithData(build_py):
    """``build_py`` that also copies :data:`DATA_DIRS` into the built package."""

    def run(self):
        super().run()
        root = Path(__file__).resolve().parent
        for name in DATA_DIRS:
            target = Path(self.build_lib) / "velcro_rl" / name
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(root / name, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildWithData})
