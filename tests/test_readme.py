"""The README's quick-start commands are the ones CI and users actually run."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    ci_command = [
        line for line in (ROOT / ".ci" / "run").read_text().splitlines()
        if line.startswith("python3 -m venv")
    ]
    assert len(ci_command) == 1, "`.ci/run` must hold exactly one install-and-test command"
    readme = (ROOT / "README.md").read_text()
    assert ci_command[0] in readme.splitlines(), "README's test command differs from .ci/run"


def test_readme_runs_the_main_recipe() -> None:
    readme = (ROOT / "README.md").read_text()
    assert "python recipes/edl_bottleneck.py" in readme
    assert (ROOT / "recipes" / "edl_bottleneck.py").exists()
