"""The package layering of DESIGN.md, as pyproject.toml's import-linter contract states it: a package imports
only packages below it, and packages on one layer are independent of each other."""
import os
import shutil
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def _lint(root: Path) -> subprocess.CompletedProcess:
    script = ("import sys; from importlinter.cli import lint_imports; "
              "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True, no_logo=True))")
    env = {**os.environ, "PYTHONPATH": str(root)}  # this tree's package, not an installed copy
    return subprocess.run([sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True)


def test_the_layers_hold():
    result = _lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "edl_torchrl layers KEPT" in result.stdout


def test_an_upward_import_breaks_the_contract(tmp_path):
    """The contract can fail: a low layer (envs) importing a high one (pipelines) is reported."""
    copy = tmp_path / "tree"
    shutil.copytree(ROOT / "edl_torchrl", copy / "edl_torchrl", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    with open(copy / "edl_torchrl" / "envs" / "soak.py", "a") as f:
        f.write("\n\ndef _upward():\n    from edl_torchrl.pipelines import edl  # noqa: F401\n")
    result = _lint(copy)
    assert result.returncode != 0 and "BROKEN" in result.stdout
    assert "edl_torchrl.envs.soak -> edl_torchrl.pipelines" in result.stdout
