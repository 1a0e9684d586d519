"""A run directory is a trustworthy record (issue 29): its inputs pinned by content and kind, its settings split
into those that define the result and those that do not, owned (a lock), never silently rewritten; refusals are
one line, before anything is written."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from edl_torchrl.cli import edl_parser, run_main
from edl_torchrl.pipelines.edl import run_edl
from edl_torchrl.pipelines.inputs import InputError, check_device
from edl_torchrl.stages import RunMismatchError, StageRunner, save_states
from edl_torchrl.stages.runner import LOCK_FILE, PRELUDE_FILES, RunLockedError
from edl_torchrl.utils import RefusedError

ROOT = Path(__file__).resolve().parents[1]
ANCHOR = ROOT / "docs" / "anchors" / "original_bottleneck_run1_centroids.json"
TINY = ["--epochs", "1", "--updates-per-epoch", "1", "--batch-episodes", "2", "--eval-rollouts", "1", "--no-progress",
        "--logger", "none"]


def bottleneck(argv):
    return run_edl(edl_parser(maze="bottleneck").parse_settings([*TINY, *argv]), "edl_bottleneck")


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.fixture
def centroids(tmp_path):
    file = tmp_path / "goals.json"
    file.write_text(ANCHOR.read_text())
    return file


@pytest.fixture
def fixed_run(tmp_path, centroids):
    """A finished one-epoch run of fixed goals (no VQ-VAE: fast)."""
    out = tmp_path / "run"
    bottleneck(["--centroids", str(centroids), "--out", str(out)])
    return out


# 1 ------------------------------------------------------------------------------------------------------------
def test_an_edited_centroids_file_is_refused_and_the_run_is_kept(fixed_run, centroids):
    before = _snapshot(fixed_run)
    data = json.loads(centroids.read_text())
    data["centroids"][0] = [data["centroids"][0][0], data["centroids"][0][1] - 0.5]  # a goal moved, still inside
    centroids.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"goals.json: its 10 goals are not the 10 goals the run in .* trained on"):
        bottleneck(["--centroids", str(centroids), "--out", str(fixed_run)])
    data["centroids"] = data["centroids"][:5]  # fewer goals: refused before the run's copy is touched
    centroids.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"its 5 goals are not the 10 goals"):
        bottleneck(["--centroids", str(centroids), "--out", str(fixed_run)])
    # the same goals in other bytes: the recorded content hash no longer matches
    centroids.write_text(json.dumps({**json.loads(ANCHOR.read_text()), "description": "edited"}))
    with pytest.raises(RunMismatchError, match=r"goals.json is not the centroids the run in .* started from \(sha256"):
        bottleneck(["--centroids", str(centroids), "--out", str(fixed_run)])
    assert _snapshot(fixed_run) == before
    record = json.loads((fixed_run / "config.json").read_text())["inputs"]["centroids"]
    assert record["kind"] == "centroids" and record["maze"] == "bottleneck" and len(record["sha256"]) == 64


# 2, 3 ---------------------------------------------------------------------------------------------------------
def _fake_run(directory: Path, run: dict) -> Path:
    directory.mkdir(parents=True)
    (directory / "config.json").write_text(json.dumps({"run": run}))
    return directory


def test_smm_buffers_of_another_maze_or_another_recipe_are_refused(tmp_path):
    from edl_torchrl.envs import get_maze

    square = _fake_run(tmp_path / "smm_square", {"recipe": "smm", "SMMOptions": {"maze": "square"}})
    edl_run = _fake_run(tmp_path / "edl_square", {"recipe": "edl", "EDLOptions": {"maze": "square"}})
    states = get_maze("square").sample_uniform(256, generator=torch.Generator().manual_seed(0))
    save_states(TensorDict(observation=states, batch_size=[256]), tmp_path / "square_states")
    for source, message in ((square, r"explored the square maze, but this run is on the bottleneck maze"),
                            (edl_run, r"is a run of recipe 'edl', not of recipes/smm.py"),
                            (tmp_path / "square_states", r"of its states lie outside the free cells of the bottleneck"),
                            (tmp_path / "nothing", r"no such directory")):
        out = tmp_path / f"out_{source.name}"
        with pytest.raises(InputError, match=message) as err:
            bottleneck(["--explore", "smm", "--smm-buffer", str(source), "--out", str(out)])
        assert "delete" not in str(err.value) and not out.exists()  # no advice to delete an input; nothing written
    unfinished = _fake_run(tmp_path / "smm_bottleneck", {"recipe": "smm", "SMMOptions": {"maze": "bottleneck"}})
    with pytest.raises(InputError, match="has not finished"):
        bottleneck(["--explore", "smm", "--smm-buffer", str(unfinished), "--out", str(tmp_path / "o")])


# 4 ------------------------------------------------------------------------------------------------------------
def test_settings_that_do_not_change_results_are_not_compared(tmp_path):
    out = tmp_path / "run"
    StageRunner(out, {"recipe": "x", "LearnConfig": {"lr": 1.0, "progress": True}}).close()
    StageRunner(out, {"recipe": "x", "LearnConfig": {"lr": 1.0, "progress": False}}).close()  # --no-progress
    assert "progress" not in json.loads((out / "config.json").read_text())["run"]["LearnConfig"]
    # a record written before the split, progress included, still resumes
    config = json.loads((out / "config.json").read_text())
    config["run"]["LearnConfig"]["progress"] = True
    (out / "config.json").write_text(json.dumps(config))
    StageRunner(out, {"recipe": "x", "LearnConfig": {"lr": 1.0, "progress": False}}).close()
    with pytest.raises(RunMismatchError, match=r"LearnConfig.lr 1.0 -> 2.0"):
        StageRunner(out, {"recipe": "x", "LearnConfig": {"lr": 2.0, "progress": False}})


# 5 ------------------------------------------------------------------------------------------------------------
def test_a_bad_centroids_file_leaves_the_out_directory_as_it_was(tmp_path, centroids):
    out = tmp_path / "run"
    for argv, message in ((["--centroids", str(tmp_path / "missing.json")], "no centroids file"),
                          (["--centroids", str(tmp_path / "bad.json")], "is not valid JSON")):
        (tmp_path / "bad.json").write_text("{not json")
        with pytest.raises(InputError, match=message):
            bottleneck([*argv, "--out", str(out)])
        assert not out.exists()
    bottleneck(["--centroids", str(centroids), "--out", str(out)])  # fixed path: the run starts
    assert json.loads((out / "stages.json").read_text())["evaluate"]["done"]


# 6 ------------------------------------------------------------------------------------------------------------
def test_out_must_be_empty_missing_or_a_run(tmp_path):
    folder = tmp_path / "docs"
    folder.mkdir()
    (folder / "curves.png").write_bytes(b"not ours")
    for force_new in (False, True):  # --force-new never deletes what is not a run
        with pytest.raises(RunMismatchError, match=r"docs is not empty \(curves.png\) and holds no run"):
            StageRunner(folder, {"recipe": "x"}, force_new=force_new)
    assert _snapshot(folder) == {"curves.png": b"not ours"}
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(RunMismatchError, match="is a file"):
        StageRunner(tmp_path / "a_file", {"recipe": "x"})
    trial = tmp_path / "sweep" / "default" / "seed_0"  # a sweep trial's directory: its log is written first
    trial.mkdir(parents=True)
    (trial / "trial.log").write_text("$ python recipes/x.py\n")
    StageRunner(trial, {"recipe": "x"}).close()
    assert (trial / "trial.log").exists() and (trial / "config.json").exists()


def test_the_sweep_writes_only_files_a_run_directory_accepts():
    from edl_torchrl.studies.sweep import DONE_FILE, LOG_FILE

    assert {DONE_FILE, LOG_FILE} <= set(PRELUDE_FILES)


# 7 ------------------------------------------------------------------------------------------------------------
def test_a_run_directory_is_locked_while_it_runs(tmp_path):
    out = tmp_path / "run"
    with StageRunner(out, {"recipe": "x"}):
        holder = json.loads((out / LOCK_FILE).read_text())
        assert holder["pid"] == os.getpid() and holder["host"]
    assert not (out / LOCK_FILE).exists()
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK_FILE).write_text(json.dumps({**holder, "pid": other.pid}))
        with pytest.raises(RunLockedError, match=rf"run is in use by pid {other.pid} on"):
            StageRunner(out, {"recipe": "x"})
    finally:
        other.kill()
        other.wait()
    # the holder died: its lock is stale and taken over
    with StageRunner(out, {"recipe": "x"}):
        assert json.loads((out / LOCK_FILE).read_text())["pid"] == holder["pid"]


# 9 ------------------------------------------------------------------------------------------------------------
def _run_recipe(argv, capsys):
    """``recipes/edl_bottleneck.py`` as its command line runs it (``run_main``): (exit status, stderr lines)."""
    sys.path.insert(0, str(ROOT / "recipes"))
    try:
        import edl_bottleneck
    finally:
        sys.path.pop(0)
    capsys.readouterr()  # what ran before
    with pytest.raises(SystemExit) as done:
        run_main(lambda: edl_bottleneck.main(argv), argv)
    return done.value.code, capsys.readouterr().err.strip().splitlines()


def test_refusals_are_one_line_without_a_traceback(tmp_path, capsys, fixed_run, centroids):
    cases = [(["--centroids", str(tmp_path / "missing.json")], "no centroids file"),
             (["--centroids", str(centroids), "--seed", "3"], "holds a run of other settings"),     # mismatch
             (["--centroids", str(centroids), "--device", "nowhere"], "is not a device")]
    (fixed_run / "stages.json").write_text("{")  # a corrupt file of the run
    cases.append((["--centroids", str(centroids)], "stages.json is not valid JSON"))
    for argv, message in cases:
        code, lines = _run_recipe([*TINY, *argv, "--out", str(fixed_run)], capsys)
        assert code == 2 and len(lines) == 1 and f": error: " in lines[0] and message in lines[0], lines
    with pytest.raises(RefusedError):  # --debug: the exception itself, with its traceback
        _run_recipe([*TINY, "--centroids", str(tmp_path / "missing.json"), "--out", str(fixed_run), "--debug"], capsys)


def test_cuda_on_a_cpu_build_says_how_to_get_a_cuda_build(monkeypatch):
    monkeypatch.setattr(torch.version, "cuda", None)
    with pytest.raises(InputError, match=r"is a CPU build; install a CUDA build .*download.pytorch.org/whl/cu"):
        check_device("cuda")
    assert check_device("cpu") == torch.device("cpu")


def test_the_recipe_command_prints_one_line_for_bad_input(tmp_path):
    """The script itself, in a fresh process: one line on stderr, exit status 2."""
    done = subprocess.run([sys.executable, str(ROOT / "recipes" / "edl_bottleneck.py"), *TINY, "--centroids",
                           str(tmp_path / "missing.json"), "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0 and "no centroids file" in done.stderr
    assert not (tmp_path / "run").exists()


# 8 ------------------------------------------------------------------------------------------------------------
def test_ctrl_c_on_a_recipe_is_one_line_and_exit_130(tmp_path, capsys, centroids, monkeypatch):
    from edl_torchrl.eval import EDLEvaluator

    def interrupted(self, actor, epoch):
        raise KeyboardInterrupt

    monkeypatch.setattr(EDLEvaluator, "__call__", interrupted)
    code, lines = _run_recipe([*TINY, "--epochs", "3", "--centroids", str(centroids), "--out", str(tmp_path / "r")],
                              capsys)
    assert code == 130 and len(lines) == 1, lines
    assert lines[0].endswith(": interrupted at epoch 1/3; rerun the same command to resume")
    assert not (tmp_path / "r" / LOCK_FILE).exists()  # the lock went with it


# 10 -----------------------------------------------------------------------------------------------------------
def test_rerunning_a_finished_run_changes_nothing(fixed_run, centroids, capsys):
    before = _snapshot(fixed_run)
    evaluation = json.loads((fixed_run / "metrics.json").read_text())["evaluation"]
    assert bottleneck(["--centroids", str(centroids), "--out", str(fixed_run), "--logger", "csv"]) == evaluation
    assert "finished before; nothing to do" in capsys.readouterr().err
    assert _snapshot(fixed_run) == before


# 12 -----------------------------------------------------------------------------------------------------------
def test_more_epochs_extend_a_finished_run(tmp_path, fixed_run, centroids):
    straight = tmp_path / "straight"
    bottleneck(["--centroids", str(centroids), "--out", str(straight), "--epochs", "2"])
    bottleneck(["--centroids", str(centroids), "--out", str(fixed_run), "--epochs", "2"])
    a, b = (json.loads((d / "metrics.json").read_text()) for d in (straight, fixed_run))
    assert b["per_epoch"]["epoch"] == [1, 2]
    for key in ("env_steps", "train_return", "loss_critic", "eval_return", "cell_coverage"):
        assert a["per_epoch"][key] == pytest.approx(b["per_epoch"][key]), key
    assert a["evaluation"]["cell_coverage"] == b["evaluation"]["cell_coverage"]
    assert json.loads((fixed_run / "config.json").read_text())["run"]["LearnConfig"]["epochs"] == 2
    with pytest.raises(RunMismatchError, match=r"LearnConfig.epochs 2 -> 1"):  # fewer epochs: another run
        bottleneck(["--centroids", str(centroids), "--out", str(fixed_run), "--epochs", "1"])


# 13 -----------------------------------------------------------------------------------------------------------
def test_the_dead_code_warning_names_a_flag_the_recipes_take():
    import re

    from edl_torchrl.cli import build_config
    from edl_torchrl.envs import get_maze
    from edl_torchrl.stages import DiscoverConfig, discover, explore_oracle

    states = explore_oracle(get_maze("square"), 256, generator=torch.Generator().manual_seed(0))
    with pytest.warns(UserWarning, match="dead codes") as caught:
        discover(states, DiscoverConfig(num_iterations=20), seed=0, progress=False)
    flags = re.findall(r"--[a-z][a-z-]+", str(caught[0].message))
    assert flags == ["--restart-dead-codes"]
    assert build_config(edl_parser().parse_args(flags), "DiscoverConfig").restart_dead_codes is True


# 11 -----------------------------------------------------------------------------------------------------------
def test_the_final_evaluation_is_the_last_point_of_its_curves(fixed_run):
    metrics = json.loads((fixed_run / "metrics.json").read_text())
    for key in ("cell_coverage", "skills_outside_by_mean", "skills_reaching_goal"):
        assert metrics["evaluation"][key] == metrics["per_epoch"][key][-1] == metrics["final"][key], key
