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


def test_readme_runs_the_main_recipe(monkeypatch) -> None:
    """The README's first command installs the package and runs the main job with its defaults, which are
    EDL+SR on the bottleneck maze at the paper's budget, written where the README says."""
    import importlib.util

    readme = (ROOT / "README.md").read_text()
    commands = [line for line in readme.splitlines() if line.startswith("python3 -m venv .venv")]
    assert commands[0] == ("python3 -m venv .venv && . .venv/bin/activate && pip install -q -c constraints.txt -e . "
                           "&& python recipes/edl_bottleneck.py")
    spec = importlib.util.spec_from_file_location("edl_bottleneck_recipe", ROOT / "recipes" / "edl_bottleneck.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    calls = []
    monkeypatch.setattr(recipe, "run_edl", lambda settings, **where: calls.append((settings, where)))
    recipe.main([])  # what `python recipes/edl_bottleneck.py` hands the pipeline
    (settings, where), = calls
    assert (settings.options.maze, settings.options.reward, settings.options.explore) == ("bottleneck", "sr", "oracle")
    assert (settings.learn.epochs, settings.learn.updates_per_epoch, settings.learn.num_envs) == (50, 50, 50)
    assert settings.discover.num_iterations == 50_000 and settings.discover.codebook_size == 10
    assert where == {"recipe": "edl_bottleneck", "default_out": "runs/edl_bottleneck_s0"}
    assert "runs/edl_bottleneck_s0" in readme


def test_readme_library_example_runs(tmp_path) -> None:
    """The "Using the library" block runs as printed, at a tiny budget (its budget line swapped)."""
    import re
    import subprocess
    import sys

    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    budget_line = "EPOCHS, VQVAE_STEPS = 50, 50_000"
    example = [block for block in blocks if budget_line in block]
    assert len(example) == 1, "README must hold one library example with the paper's budget line"
    script = tmp_path / "example.py"
    script.write_text(example[0].replace(budget_line, "EPOCHS, VQVAE_STEPS = 1, 200"))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    coverage = float(re.search(r"cell coverage ([0-9.]+)", done.stdout).group(1))
    assert 0.0 < coverage <= 1.0
