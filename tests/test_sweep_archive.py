"""``recipes/sweep.py archive``: a sweep's finished results, small, read by summarize and status as the sweep."""
import json
import subprocess
import sys

import pytest

from edl_torchrl.studies import SweepError, SweepSpec, archive_sweep, load_sweep, plan_trials, sweep_status
from edl_torchrl.studies.archive import ARCHIVE_NOTE, round_floats
from edl_torchrl.studies.cluster import PROJECT_ROOT
from edl_torchrl.studies.sweep import DONE_FILE, SPEC_FILE

SWEEP = PROJECT_ROOT / "recipes" / "sweep.py"
EXTRA = ("--maze", "square", "--epochs", "3")


def _sweep(path, seeds, finished, extra=EXTRA):
    """A sweep directory of reverse_mi runs: the ``finished`` seeds done (with bulky files beside their
    results), the others stopped after one epoch."""
    spec = SweepSpec("reverse_mi", seeds=tuple(seeds), extra=extra)
    path.mkdir(parents=True)
    (path / SPEC_FILE).write_text(json.dumps(spec.to_json()))
    for trial in plan_trials(spec, path):
        run = trial.run_dir
        run.mkdir(parents=True)
        epochs = 3 if trial.seed in finished else 1
        coverage = [0.1 * trial.seed + 0.123456789 * e for e in range(1, epochs + 1)]
        metrics = {"per_epoch": {"epoch": list(range(1, epochs + 1)), "cell_coverage": coverage,
                                 "skill_goal_success": [[0.5, 1 / 3]] * epochs},
                   "final": {"cell_coverage": coverage[-1], "skills_outside_by_mean": trial.seed + 1}}
        (run / "metrics.json").write_text(json.dumps(metrics))
        (run / "config.json").write_text(json.dumps({"run": {"seed": trial.seed}, "learn": {"lr": 3e-4}}))
        (run / "checkpoint.pt").write_bytes(b"\0" * 4096)
        (run / "trial.log").write_text("training...\n")
        if trial.seed in finished:
            (run / DONE_FILE).write_text(json.dumps({"seconds": 61.23456789}))
    return spec


def test_the_archive_holds_the_finished_trials_results_rounded_and_summarize_reads_it_as_the_sweep(tmp_path):
    _sweep(tmp_path / "runs" / "a", seeds=(0, 1, 2), finished=(0, 1))
    report = archive_sweep(tmp_path / "runs" / "a", tmp_path / "archive")
    assert report.added == ("seed=0", "seed=1") and report.unfinished == ("seed=2",) and not report.already
    assert report.summary() == f"2 trials archived into {tmp_path / 'archive'}; 1 unfinished left out (seed=2)"
    kept = sorted(p.relative_to(tmp_path / "archive").as_posix() for p in (tmp_path / "archive").rglob("*")
                  if p.is_file())
    assert kept == [ARCHIVE_NOTE, "default/seed_0/config.json", "default/seed_0/metrics.json",
                    f"default/seed_0/{DONE_FILE}", "default/seed_1/config.json", "default/seed_1/metrics.json",
                    f"default/seed_1/{DONE_FILE}", SPEC_FILE]
    metrics = json.loads((tmp_path / "archive" / "default" / "seed_1" / "metrics.json").read_text())
    assert metrics["per_epoch"]["cell_coverage"] == [0.22346, 0.34691, 0.47037]
    assert metrics["per_epoch"]["skill_goal_success"][0] == [0.5, 0.33333]
    assert metrics["final"]["skills_outside_by_mean"] == 2 and isinstance(metrics["final"]["skills_outside_by_mean"], int)
    assert json.loads((tmp_path / "archive" / SPEC_FILE).read_text())["seeds"] == [0, 1]

    _, source, missing = load_sweep(tmp_path / "runs" / "a")
    _, archived, nothing_missing = load_sweep(tmp_path / "archive")
    assert missing == ["seed=2"] and nothing_missing == []
    assert archived[0].seeds == source[0].seeds == [0, 1]
    for ours, theirs in zip(archived[0].finals, source[0].finals):
        assert ours == pytest.approx(theirs, rel=1e-4)
    assert [t.state for t in sweep_status(tmp_path / "archive").trials] == ["finished", "finished"]


def test_seeds_from_another_run_of_the_same_sweep_add_to_the_archive_and_none_is_archived_twice(tmp_path):
    _sweep(tmp_path / "runs" / "a", seeds=(0, 1), finished=(0, 1))
    _sweep(tmp_path / "runs" / "b", seeds=(1, 2), finished=(1, 2))  # seed 1 again: the archive keeps its first
    archive_sweep(tmp_path / "runs" / "a", tmp_path / "archive")
    before = (tmp_path / "archive" / "default" / "seed_1" / "metrics.json").read_text()
    report = archive_sweep(tmp_path / "runs" / "b", tmp_path / "archive")
    assert report.added == ("seed=2",) and report.already == ("seed=1",)
    assert (tmp_path / "archive" / "default" / "seed_1" / "metrics.json").read_text() == before
    assert json.loads((tmp_path / "archive" / SPEC_FILE).read_text())["seeds"] == [0, 1, 2]
    trials = json.loads((tmp_path / "archive" / ARCHIVE_NOTE).read_text())["trials"]
    assert sorted(trials) == ["default/seed_0", "default/seed_1", "default/seed_2"]
    assert trials["default/seed_2"]["source"].endswith("runs/b/default/seed_2")
    assert load_sweep(tmp_path / "archive")[1][0].seeds == [0, 1, 2]


def test_bad_archives_are_refused_before_anything_is_written(tmp_path):
    _sweep(tmp_path / "runs" / "a", seeds=(0,), finished=(0,))
    _sweep(tmp_path / "runs" / "other", seeds=(0,), finished=(0,), extra=("--maze", "tree", "--epochs", "3"))
    archive_sweep(tmp_path / "runs" / "a", tmp_path / "archive")
    with pytest.raises(SweepError, match="archives another sweep"):
        archive_sweep(tmp_path / "runs" / "other", tmp_path / "archive")
    with pytest.raises(SweepError, match="is not a sweep archive"):
        archive_sweep(tmp_path / "runs" / "other", tmp_path / "runs" / "a")  # a sweep, not an archive
    with pytest.raises(SweepError, match="not a sweep directory"):
        archive_sweep(tmp_path / "nothing", tmp_path / "elsewhere")
    with pytest.raises(SweepError, match="digits must be at least 3"):
        archive_sweep(tmp_path / "runs" / "a", tmp_path / "elsewhere", digits=2)
    assert not (tmp_path / "elsewhere").exists()
    (tmp_path / "archive" / ARCHIVE_NOTE).write_text("{not json")
    with pytest.raises(SweepError, match="cannot be read"):
        archive_sweep(tmp_path / "runs" / "a", tmp_path / "archive")
    (tmp_path / "archive" / ARCHIVE_NOTE).write_text("{}")
    assert json.loads((tmp_path / "archive" / SPEC_FILE).read_text())["extra"] == list(EXTRA)


def test_round_floats_keeps_significant_digits_and_leaves_the_rest():
    assert round_floats({"a": [1234.5678, 0.000123456, -2.5e-7, 0.0], "b": 7, "c": True, "d": "x",
                         "e": float("nan")}, 3)["a"] == [1230.0, 0.000123, -2.5e-7, 0.0]
    same = round_floats({"b": 7, "c": True, "d": "x"}, 3)
    assert same == {"b": 7, "c": True, "d": "x"} and same["c"] is True


def test_the_command_archives_and_says_what_it_did(tmp_path):
    _sweep(tmp_path / "runs" / "a", seeds=(0, 1), finished=(0,))
    done = subprocess.run([sys.executable, str(SWEEP), "archive", str(tmp_path / "runs" / "a"), "--out",
                           str(tmp_path / "archive"), "--digits", "4"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == (f"sweep: 1 trial archived into {tmp_path / 'archive'}; 1 unfinished left out "
                                   "(seed=1)")
    assert json.loads((tmp_path / "archive" / "default" / "seed_0" / DONE_FILE).read_text()) == {"seconds": 61.23}
    refused = subprocess.run([sys.executable, str(SWEEP), "archive", str(tmp_path / "runs" / "a"), "--out",
                              str(tmp_path / "runs")], capture_output=True, text=True)
    assert refused.returncode == 1 and "is not a sweep archive" in refused.stderr
