"""Where the package's data lives: the Hydra config tree and the shipped models.

In the repository they are top-level folders (``conf/``, ``pretrained/``, the project's fixed shape);
a built wheel carries them inside the package (``velcro_rl/conf``, ``velcro_rl/pretrained``, mapped
by ``[tool.setuptools.package-dir]`` in ``pyproject.toml``). These helpers find either, so an
installed wheel trains and evaluates from any working directory and a checkout (editable install)
reads its own folders.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]


def data_dir(name: str) -> Path:
    """The folder ``name`` (``"conf"`` or ``"pretrained"``): inside the installed package, else the
    checkout's top-level one. Raises ``FileNotFoundError`` naming both places when neither exists."""
    for candidate in (_PACKAGE / name, _PACKAGE.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"velcro_rl's {name!r} folder is missing: looked in {_PACKAGE / name} (an installed wheel) and "
        f"{_PACKAGE.parent / name} (a source checkout); reinstall the package"
    )


def conf_dir() -> str:
    """The Hydra config tree (``conf/``), as the string ``hydra.main(config_path=...)`` takes."""
    return str(data_dir("conf"))


def pretrained_path(filename: str) -> Path:
    """A shipped model file under ``pretrained/`` (it may not exist: callers say what is missing)."""
    return data_dir("pretrained") / filename
