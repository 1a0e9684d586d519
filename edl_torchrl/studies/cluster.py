"""What a sweep sends to a Ray cluster: this checkout's code (Ray's ``runtime_env``), optionally its pinned
dependencies, and trial flags whose paths mean the same on every node.

No node needs the checkout: ``ray.init(address, runtime_env=code_runtime_env())`` uploads the project's
files (what ``.gitignore`` leaves, minus ``.git``, ``runs`` and the virtual environment) and every Ray
worker imports the package from that copy and runs its recipes there, from its root. Flag values that are
files of the checkout are rewritten relative to that root; flag values the upload leaves out are refused
before anything runs.
"""
from __future__ import annotations

import os
import re
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["ClusterInputError", "PROJECT_ROOT", "SHIPPED_EXCLUDES", "code_runtime_env", "pinned_dependencies", "shipped_argv"]

PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: Never uploaded, whatever ``.gitignore`` says: history, results and environments.
SHIPPED_EXCLUDES = (".git", ".venv", "venv", "runs", "outputs", "**/__pycache__", "*.egg-info")


class ClusterInputError(ValueError):
    """A sweep's input that the cluster's nodes would not have (raised before anything runs)."""


def _requirement_name(requirement: str) -> str:
    return re.split(r"[\s<>=!~;\[]", requirement.strip(), maxsplit=1)[0].lower().replace("_", "-")


def pinned_dependencies(root: Path = PROJECT_ROOT, extras: Sequence[str] = ("sweep",)) -> list[str]:
    """The project's dependencies (and ``extras``) from ``pyproject.toml``, each pinned to its version in
    ``constraints.txt`` where that file pins it: the set the project is verified with."""
    try:
        import tomllib
    except ModuleNotFoundError as err:  # Python 3.10
        raise ClusterInputError("reading pyproject.toml needs Python 3.11 (tomllib)") from err
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    wanted = list(project.get("dependencies", []))
    for extra in extras:
        wanted += project.get("optional-dependencies", {}).get(extra, [])
    pins = {}  # name -> pinned version
    constraints = root / "constraints.txt"
    if constraints.exists():
        for line in constraints.read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if "==" in line:
                pins[_requirement_name(line)] = line.split("==", 1)[1].strip()
    pinned = []
    for requirement in wanted:
        name = _requirement_name(requirement)
        if name in pins:  # the pinned version, keeping the requirement's extras (ray[tune])
            base, extra_names = re.match(r"^\s*([\w.-]+)(\[[^\]]*\])?", requirement).groups()
            requirement = f"{base}{extra_names or ''}=={pins[name]}"
        if requirement not in pinned:
            pinned.append(requirement)
    return pinned


def code_runtime_env(root: Path = PROJECT_ROOT, *, pip: bool = False, exclude: Sequence[str] = ()) -> dict[str, Any]:
    """Ray's ``runtime_env`` that ships ``root`` to every worker (``working_dir``; Ray puts it first on
    ``PYTHONPATH``), leaving out :data:`SHIPPED_EXCLUDES` and ``exclude``; with ``pip``, each node also
    installs :func:`pinned_dependencies` (into a virtual environment that sees what the node already has).
    Leave ``pip`` off where the nodes run an image with the dependencies in it."""
    if not (root / "recipes").is_dir() or not (root / "edl_torchrl").is_dir():
        raise ClusterInputError(f"{root} is not a checkout of edl_torchrl (no recipes/ beside edl_torchrl/): sweeps "
                                "on a cluster ship the checkout they run from")
    env: dict[str, Any] = {"working_dir": str(root), "excludes": [*SHIPPED_EXCLUDES, *exclude],
                           "env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
    if pip:
        env["pip"] = {"packages": pinned_dependencies(root), "pip_check": False}
    return env


def _ignored(root: Path, relative: Path) -> bool:
    """Whether the upload leaves ``relative`` out (an excluded directory, or ignored by git)."""
    if relative.parts and relative.parts[0] in {e for e in SHIPPED_EXCLUDES if "*" not in e}:
        return True
    try:
        result = subprocess.run(["git", "check-ignore", "-q", str(relative)], cwd=root, capture_output=True)
    except OSError:  # no git: only the explicit excludes are known
        return False
    return result.returncode == 0


def shipped_argv(argv: Sequence[str], root: Path = PROJECT_ROOT, cwd: Path | None = None) -> list[str]:
    """``argv`` as the shipped copy of ``root`` reads it from its root: values naming files or directories
    of the checkout become paths relative to ``root``; one the upload leaves out raises
    :class:`ClusterInputError`; paths outside the checkout stay as they are (every node needs them there)."""
    cwd = Path(cwd or os.getcwd())
    out = []
    for value in argv:
        if value.startswith("-") or not value:
            out.append(value)
            continue
        path = Path(value) if os.path.isabs(value) else cwd / value
        if not path.exists():
            out.append(value)
            continue
        try:
            relative = path.resolve().relative_to(root.resolve())
        except ValueError:
            out.append(value)
            continue
        if _ignored(root, relative):
            raise ClusterInputError(f"{value} is not sent to the cluster (Ray's upload of {root} leaves out ignored "
                                    "files); copy it somewhere every node reads (the sweep's storage, a shared disk) "
                                    "and pass that path")
        out.append(relative.as_posix())
    return out
