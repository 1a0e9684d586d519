"""A run directory is a trustworthy record (issue 29): its inputs pinned by content and kind, its settings split
into those that define the result and those that do not, owned (a lock), never silently rewritten; refusals are
one line, before anything is written."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from edl_torchrl.stages import RunMismatchError, StageRunner
from edl_torchrl.stages.runner import LOCK_FILE, PRELUDE_FILES, RunLockedError


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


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
