"""The built-in scenarios, shipped inside the package, and how a command-line name finds them.

``paper-single`` and ``paper-multi`` are the paper's two examples, ``fleet-10x10`` the simulator
bench's fleet. Every command that takes a scenario takes a path or one of these names: a path that
exists is a path; otherwise a bare name (no directory part, ``.toml`` optional) is a built-in one.
:func:`resolve_builtin` does the same for any other package of TOML files (the planner's configs).

The files are package data (importlib.resources), so an installed command finds them from any
directory; ``mission-planner scenarios export NAME DIR`` writes one out to start from.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

from protocol.scenario import Scenario, ScenarioError, load_scenario

__all__ = [
    "Builtin",
    "builtin_files",
    "load_named_scenario",
    "resolve_builtin",
    "resolve_scenario",
    "scenario_dir",
]

_SUFFIX = ".toml"


@dataclass(frozen=True)
class Builtin:
    """One shipped TOML file: its name (the file's stem), path and the first sentence of its
    leading comment."""

    name: str
    path: Path
    summary: str


def _package_dir(package: str) -> Path:
    # A regular package's files() is a pathlib.Path: the loaders and `export` need real paths.
    return Path(str(files(package)))


def scenario_dir() -> Path:
    """The directory of the built-in scenario files."""
    return _package_dir(__name__)


def _summary(path: Path) -> str:
    """The first sentence of the file's leading comment."""
    words = []
    for line in path.read_text(encoding="utf-8").splitlines():
        text = line.removeprefix("#").strip()
        if not line.startswith("#") or not text:
            break
        words.append(text)
    sentence, _, _ = " ".join(words).partition(". ")
    return sentence.removesuffix(".").rstrip(":")


def builtin_files(package: str = __name__) -> list[Builtin]:
    """The TOML files shipped in ``package``, by name."""
    directory = _package_dir(package)
    return [
        Builtin(path.stem, path, _summary(path))
        for path in sorted(directory.glob(f"*{_SUFFIX}"), key=lambda p: p.stem)
    ]


def resolve_builtin(value: str | Path, package: str = __name__) -> Path:
    """``value`` as a path if it exists, else the built-in file of that bare name, else the path
    itself (whose loader then says that there is no such file)."""
    path = Path(value)
    if path.exists() or any(separator in str(value) for separator in {"/", os.sep}):
        return path
    builtin = _package_dir(package) / f"{path.name.removesuffix(_SUFFIX)}{_SUFFIX}"
    return builtin if builtin.is_file() else path


def resolve_scenario(value: str | Path) -> Path:
    """A scenario argument (a path or a built-in name) as the path of its file."""
    return resolve_builtin(value, __name__)


def load_named_scenario(value: str | Path) -> tuple[Path, Scenario]:
    """The file a scenario argument names and the scenario in it; ScenarioError if there is
    none, listing the built-in names when the argument is neither a file nor one of them."""
    path = resolve_scenario(value)
    if not path.exists():
        names = ", ".join(builtin.name for builtin in builtin_files())
        raise ScenarioError(
            str(value), [("(file)", f"no such file, nor a built-in scenario ({names})")]
        )
    return path, load_scenario(path)
