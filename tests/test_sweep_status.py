"""``recipes/sweep.py status``: each trial's state, epoch and time left, read from its run directory alone."""
import json
import socket
import subprocess
import sys

import pytest

from edl_torchrl.studies import SweepError, SweepSpec, plan_trials, sweep_status
from edl_torchrl.studies.cluster import PROJECT_ROOT
from edl_torchrl.studies.sweep import DONE_FILE, SPEC_FILE

SWEEP = PROJECT_ROOT / "recipes" / "sweep.py"

EXTRA = ("--maze", "square", "--epochs", "4")


def _lock(run_dir, pid: int) -> None:
    (run_dir / "run.lock").write_text(json.dumps({"pid": pid, "host": socket.gethostname()}))


def _started(run_dir, epoch_times) -> None:
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps({"run": {"recipe": "reverse_mi"}, "learn": {"epochs": 4}}))
    per_epoch = {"epoch": list(range(1, len(epoch_times) + 1)), "epoch_time": list(epoch_times)}
    (run_dir / "metrics.json").write_text(json.dumps({"per_epoch": per_epoch}))


@pytest.fixture
def live_pid():
    process = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    yield process.pid
    process.kill()
    process.wait()


def test_each_trial_s_state_and_the_time_left(tmp_path, live_pid):
    out = tmp_path / "sweep"
    out.mkdir()
    spec = SweepSpec("reverse_mi", seeds=(0, 1, 2, 3), extra=EXTRA)
    (out / SPEC_FILE).write_text(json.dumps(spec.to_json()))
    done, running, stopped, waiting = (t.run_dir for t in plan_trials(spec, out))
    done.mkdir(parents=True)
    (done / DONE_FILE).write_text(json.dumps({"seconds": 600.0}))
    (done / "metrics.json").write_text(json.dumps({"evaluation": {"cell_coverage": 0.5, "mi": 1.0}}))
    _started(running, [10.0, 20.0])
    _lock(running, live_pid)
    _started(stopped, [5.0])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    _lock(stopped, dead.pid)  # its process has ended: a stale lock

    status = sweep_status(out)
    states = {t.label: t for t in status.trials}
    assert [t.state for t in status.trials] == ["finished", "running", "stopped", "not started"]
    assert states["default/seed_0"].seconds == 600 and states["default/seed_0"].shown == (("cell_coverage", 0.5),)
    now = states["default/seed_1"]
    assert (now.epochs_done, now.epochs, now.seconds_per_epoch, now.seconds_left) == (2, 4, 15.0, 30.0)
    assert states["default/seed_2"].epochs_done == 1
    # the running trial's 30 s, the stopped one's 3 epochs at 5 s (it resumes), then the trial not started at the
    # finished one's 600 s, one at a time
    assert status.seconds_left == pytest.approx(645.0)
    text = status.render()
    assert "1 finished, 1 running, 1 stopped, 1 not started; about 10.8 min left at 1 at a time" in text
    assert "epoch 2/4  15.0 s/epoch  30 s left" in text and "10.0 min  cell_coverage 0.5" in text

    # nothing running any more: the sweep is stopped, and says how to go on
    (running / "run.lock").unlink()
    assert "stopped: rerun its sweep command to resume" in sweep_status(out).render()


def test_before_any_epoch_the_stage_is_shown_and_the_time_left_is_unknown(tmp_path, live_pid):
    out = tmp_path / "sweep"
    out.mkdir()
    spec = SweepSpec("reverse_mi", seeds=(0, 1), extra=EXTRA)
    (out / SPEC_FILE).write_text(json.dumps(spec.to_json()))
    first = plan_trials(spec, out)[0].run_dir
    _started(first, [])
    (first / "stages.json").write_text(json.dumps({"explore": {"done": True}, "discover": {"done": False}}))
    _lock(first, live_pid)
    status = sweep_status(out)
    assert status.trials[0].stage == "after explore" and status.seconds_left is None
    assert "time left unknown until a trial has run an epoch" in status.render()
    assert "default/seed_0  running      after explore" in status.render()


def test_the_command_prints_it_for_every_sweep_below_a_directory_and_refuses_one_without_sweeps(tmp_path):
    for name, seeds in (("b", (3,)), ("a", (0, 1))):
        out = tmp_path / "results" / name
        out.mkdir(parents=True)
        (out / SPEC_FILE).write_text(json.dumps(SweepSpec("reverse_mi", seeds=seeds, extra=EXTRA).to_json()))
    shown = subprocess.run([sys.executable, str(SWEEP), "status", str(tmp_path / "results" / "b")],
                           capture_output=True, text=True)
    assert shown.returncode == 0 and "(reverse_mi, 1 trial): 1 not started" in shown.stdout
    assert "default/seed_3  not started" in shown.stdout
    tree = subprocess.run([sys.executable, str(SWEEP), "status", str(tmp_path / "results"), "--brief"],
                          capture_output=True, text=True)
    assert tree.returncode == 0 and tree.stdout.splitlines() == [
        f"{tmp_path / 'results' / 'a'} (reverse_mi, 2 trials): 2 not started; time left unknown until a trial has run an epoch",
        f"{tmp_path / 'results' / 'b'} (reverse_mi, 1 trial): 1 not started; time left unknown until a trial has run an epoch"]
    (tmp_path / "empty").mkdir()
    refused = subprocess.run([sys.executable, str(SWEEP), "status", str(tmp_path / "empty")], capture_output=True,
                             text=True)
    assert refused.returncode == 1 and "is not a sweep directory (no sweep.json) and holds none" in refused.stderr
    with pytest.raises(SweepError, match="not a sweep directory"):
        sweep_status(tmp_path / "missing")
