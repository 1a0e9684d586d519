"""The sweep tool on real Ray: a tiny grid of 2 trials, resume, summaries with CIs, refused inputs."""
import json
import math
import shutil

import pytest

from edl_torchrl.studies import (SweepError, SweepSpec, bootstrap_ci, bootstrap_difference, parse_grid, plan_trials,
                                 run_sweep, summarize_sweep, summarize_sweeps, sweep_status)
from edl_torchrl.studies.sweep import DONE_FILE, TIME_FILE, run_trial_process, trial_seconds

TINY_MI = ("--maze", "square", "--epochs", "2", "--updates-per-epoch", "2", "--batch-episodes", "8", "--eval-rollouts", "2")


def test_grid_parsing_and_trial_plan(tmp_path):
    grid = parse_grid(["adam=original,torch", "--num-skills=4,6"])
    assert grid == (("--adam", ("original", "torch")), ("--num-skills", ("4", "6")))
    spec = SweepSpec("reverse_mi", seeds=(0, 1), grid=grid, extra=TINY_MI)
    trials = plan_trials(spec, tmp_path)
    assert len(trials) == 8 and len({t.run_dir for t in trials}) == 8
    first = trials[0]
    assert first.run_dir == tmp_path / "adam-original__num-skills-4" / "seed_0"
    assert first.argv[-5:] == ("--seed", "0", "--out", str(first.run_dir), "--no-progress")
    assert "--adam" in first.argv and first.label == "adam=original num-skills=4 seed=0"
    # an on/off flag takes on/off values; a file value is named by its stem
    smm = plan_trials(SweepSpec("smm", (0,), parse_grid(["shared-policy=on,off"])), tmp_path)
    assert ["--shared-policy" in t.argv for t in smm] == [True, False]
    edl = plan_trials(SweepSpec("edl_bottleneck", (0,), parse_grid(["centroids=docs/anchors/layout.json"])), tmp_path)
    assert edl[0].run_dir.parent.name == "centroids-layout"


@pytest.mark.parametrize("spec, message", [
    (SweepSpec("nope", (0,)), "unknown recipe"),
    (SweepSpec("reverse_mi", ()), "seeds"),
    (SweepSpec("reverse_mi", (0, 0)), "seeds"),
    (SweepSpec("reverse_mi", (0,), parse_grid(["fooflag=1,2"])), "has no flag --fooflag"),
    (SweepSpec("reverse_mi", (0,), parse_grid(["adam=sgd"])), "invalid choice: 'sgd'"),
    (SweepSpec("reverse_mi", (0,), extra=("--seed", "3")), "set by the sweep"),
    (SweepSpec("reverse_mi", (0,), extra=("--epochs", "0")), "must be >= 1"),
    (SweepSpec("smm", (0,), parse_grid(["shared-policy=maybe"])), "on/off flag"),
])
def test_bad_sweeps_are_refused_before_anything_runs(tmp_path, spec, message):
    with pytest.raises(SweepError, match=message):
        run_sweep(spec, tmp_path / "sweep")
    assert not (tmp_path / "sweep").exists()


@pytest.mark.parametrize("items", [["adam"], ["adam="], ["adam=a,,b"], ["adam=a,a"], ["adam=a", "adam=b"]])
def test_bad_grids(items):
    with pytest.raises(SweepError):
        parse_grid(items)


def test_unreachable_cluster_is_one_clear_error(tmp_path):
    with pytest.raises(SweepError, match="no Ray cluster at --address 127.0.0.1:1"):
        run_sweep(SweepSpec("reverse_mi", (0,), extra=TINY_MI), tmp_path / "sweep", address="127.0.0.1:1")
    assert not (tmp_path / "sweep").exists()


def test_bootstrap_intervals():
    mean, low, high = bootstrap_ci([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5 and 1.0 <= low < 2.5 < high <= 4.0
    assert bootstrap_ci([5.0]) == (5.0, 5.0, 5.0) and all(math.isnan(x) for x in bootstrap_ci([]))
    assert bootstrap_ci([1.0, 2.0, 3.0]) == bootstrap_ci([1.0, 2.0, 3.0])  # seeded
    d, lo, hi = bootstrap_difference([0.0, 0.1, 0.2], [1.0, 1.1, 1.2])
    assert d == pytest.approx(1.0) and lo > 0.7 and hi < 1.3


def test_sweep_on_ray_resumes_and_summarises(tmp_path):
    out = tmp_path / "sweep"
    spec = SweepSpec("reverse_mi", seeds=(0,), grid=parse_grid(["adam=original,torch"]), extra=TINY_MI)
    run_sweep(spec, out)
    trials = plan_trials(spec, out)
    assert all(t.finished for t in trials)
    for t in trials:
        per_epoch = json.loads((t.run_dir / "metrics.json").read_text())["per_epoch"]
        assert per_epoch["epoch"] == [1, 2]
        assert json.loads((t.run_dir / "config.json").read_text())["learn"]["adam"] == dict(t.setting)["--adam"]
    # a directory of another grid is refused; nothing is overwritten
    other = SweepSpec("reverse_mi", seeds=(0,), grid=parse_grid(["adam=torch"]), extra=TINY_MI)
    with pytest.raises(SweepError, match="holds another sweep"):
        run_sweep(other, out)
    # finished trials are skipped; an interrupted one (no done marker) resumes from its checkpoint
    stamp = (trials[0].run_dir / "metrics.json").stat().st_mtime_ns
    checkpoint = trials[1].run_dir / "checkpoint.pt"
    checkpoint_stamp = checkpoint.stat().st_mtime_ns
    (trials[1].run_dir / DONE_FILE).unlink()
    status = sweep_status(out)  # read from the files: the first done, the second stopped after its last epoch
    assert [(t.state, t.epochs_done, t.epochs) for t in status.trials] == [("finished", 0, None), ("stopped", 2, 2)]
    assert "rerun its sweep command to resume" in status.render()
    run_sweep(spec, out)
    assert (trials[0].run_dir / "metrics.json").stat().st_mtime_ns == stamp
    assert trials[1].finished and checkpoint.stat().st_mtime_ns == checkpoint_stamp  # resumed after its last epoch
    log = (trials[1].run_dir / "trial.log").read_text()
    assert log.count("$ ") == 2  # ran twice: once in full, once resuming
    done = json.loads((trials[1].run_dir / DONE_FILE).read_text())  # its time counts both runs
    assert len(done["segments"]) == 2 and done["seconds"] == pytest.approx(sum(done["segments"]))
    assert "segments" not in json.loads((trials[0].run_dir / DONE_FILE).read_text())
    summary = summarize_sweep(out, epochs=[1, 2]).read_text()
    assert "adam=original" in summary and "cell_coverage @ epoch 2" in summary and "(1)" in summary
    assert "Difference from `adam=original`" in summary
    assert (out / "summary.csv").read_text().startswith("setting,metric,n,mean,ci_low,ci_high,values")
    assert (out / "curves.png").stat().st_size > 0
    # two sweeps side by side: every setting labelled by its sweep, differences from the first
    shutil.copytree(out, tmp_path / "copy", ignore=shutil.ignore_patterns("_ray"))
    both = summarize_sweeps([out, tmp_path / "copy"], tmp_path / "both", labels=["a", "b"], epochs=[2]).read_text()
    assert "| a: adam=original | a: adam=torch | b: adam=original | b: adam=torch |" in both
    assert "Difference from `a: adam=original`" in both and (tmp_path / "both" / "curves.png").exists()
    with pytest.raises(SweepError, match="2 labels for 1"):
        summarize_sweeps([out], tmp_path / "x", labels=["a", "b"])
    # a trial dir that is not finished is left out of the summary, and said so
    shutil.rmtree(trials[1].run_dir)
    assert "Not finished (left out): adam=torch seed=0" in summarize_sweep(out).read_text()


def test_trials_of_several_sweeps_are_named_by_their_sweep_directory(tmp_path):
    """One recipe in several sweeps (e.g. a downstream study's task x controller): progress lines and failure
    reports name each trial by its sweep directory, not only by its seed."""
    from types import SimpleNamespace

    from edl_torchrl.studies.sweep import _trial_label

    trial = SimpleNamespace(label="seed=0")
    outs = [tmp_path / "above_room" / "edl", tmp_path / "above_room" / "flat"]
    assert _trial_label(outs, outs[0], trial) == "edl seed=0"
    outs.append(tmp_path / "far_corner" / "edl")
    assert _trial_label(outs, outs[2], trial) == "far_corner/edl seed=0"
    assert _trial_label(outs[:1], outs[0], trial) == "seed=0"


def _fake_sweep(directory, seeds, coverage_by_seed, mazes=None):
    """A finished sweep directory written by hand: per seed (and maze, if a ``--maze`` grid is given, the
    curves keyed by ``(maze, seed)``), a 2-epoch ``cell_coverage`` curve."""
    grid = (("--maze", tuple(mazes)),) if mazes else ()
    spec = SweepSpec("smm", seeds=tuple(seeds), grid=grid, extra=("--epochs", "2"))
    directory.mkdir(parents=True)
    (directory / "sweep.json").write_text(json.dumps(spec.to_json()))
    for trial in plan_trials(spec, directory):
        trial.run_dir.mkdir(parents=True)
        curve = coverage_by_seed[(trial.setting[0][1], trial.seed) if mazes else trial.seed]
        (trial.run_dir / "metrics.json").write_text(json.dumps({"per_epoch": {"cell_coverage": curve}}))
        (trial.run_dir / DONE_FILE).write_text("{}")


def test_summaries_pool_sweeps_by_label_and_pair_seeds(tmp_path):
    eager = {0: [0.5, 0.6], 1: [0.7, 0.8], 2: [0.2, 0.9], 3: [0.9, 0.4]}
    shifted = {seed: [v + 0.01 * (1 + seed % 2) for v in curve] for seed, curve in eager.items()}
    _fake_sweep(tmp_path / "eager_a", [0, 1], eager)
    _fake_sweep(tmp_path / "eager_b", [2, 3], eager)
    _fake_sweep(tmp_path / "other", [0, 1, 2, 3], shifted)
    summary = summarize_sweeps([tmp_path / "eager_a", tmp_path / "eager_b", tmp_path / "other"], tmp_path / "out",
                               labels=["eager", "eager", "other"], epochs=[2]).read_text()
    assert "| metric | eager: default | other: default |" in summary  # the two eager sweeps pooled
    assert "| cell_coverage @ epoch 2 | 0.675 [" in summary and "(4) |" in summary
    # seeds vary far more than the shift: unpaired, the CI spans 0; paired by seed it is +0.01..+0.02 on 4 seeds
    unpaired = summary.split("Difference from")[1].split("Paired by seed")[0]
    paired = summary.split("Paired by seed")[1]
    row = next(line for line in unpaired.splitlines() if line.startswith("| cell_coverage @ epoch 2 |"))
    assert row.startswith("| cell_coverage @ epoch 2 | +0.015 [-") and not row.endswith("** |")
    assert "| cell_coverage @ epoch 2 | +0.015 [+0.01, +0.02] (4) ** |" in paired
    with pytest.raises(SweepError, match=r"seed\(s\) \[0, 1\] are in two of the sweeps"):
        summarize_sweeps([tmp_path / "eager_a", tmp_path / "eager_a"], tmp_path / "x", labels=["e", "e"])


def test_paired_differences_of_several_sweeps_are_taken_at_the_same_grid_point(tmp_path):
    seeds = [0, 1, 2]
    base = {(maze, seed): [0.1 * seed + offset] * 2 for maze, offset in (("square", 0.5), ("tree", 0.2))
            for seed in seeds}
    shifted = {key: [v + (0.01 if key[0] == "square" else -0.03) for v in curve] for key, curve in base.items()}
    _fake_sweep(tmp_path / "eager", seeds, base, mazes=["square", "tree"])
    _fake_sweep(tmp_path / "compiled", seeds, shifted, mazes=["square", "tree"])
    summary = summarize_sweeps([tmp_path / "eager", tmp_path / "compiled"], tmp_path / "out",
                               labels=["eager", "compiled"], epochs=[2]).read_text()
    paired = summary.split("Paired by seed")[1]
    header = next(line for line in paired.splitlines() if line.startswith("| metric |"))
    assert header == ("| metric | compiled: maze=square − eager: maze=square | "
                      "compiled: maze=tree − eager: maze=tree |")  # each maze against its own baseline
    assert "| cell_coverage @ epoch 2 | +0.01 [+0.01, +0.01] (3) ** | -0.03 [-0.03, -0.03] (3) ** |" in paired


def test_a_window_tabulates_whether_a_result_held(tmp_path):
    # seed 0 learns and keeps it; seed 1 learns, then forgets at epoch 4; seed 2 stopped after 3 epochs
    curves = {0: [0.2, 0.9, 0.9, 0.9], 1: [0.3, 0.9, 0.9, 0.1], 2: [0.2, 0.8, 0.8]}
    _fake_sweep(tmp_path / "s", [0, 1, 2], curves)
    summary = summarize_sweeps([tmp_path / "s"], tmp_path / "out", epochs=[4], window=(2, 4)).read_text()
    assert "| cell_coverage @ epoch 4 | 0.5 [" in summary
    assert "| cell_coverage min over epochs 2–4 | 0.5 [0.1, 0.9] (2) |" in summary      # seed 2 did not reach 4
    assert "| cell_coverage mean over epochs 2–4 | 0.767 [0.633, 0.9] (2) |" in summary
    with pytest.raises(SweepError, match="FIRST LAST"):
        summarize_sweeps([tmp_path / "s"], tmp_path / "x", window=(3, 2))


def test_a_stopped_trial_s_time_is_kept_and_added_to_its_resumed_run(tmp_path):
    """``trial_time.json`` is rewritten while the recipe runs (what a killed run leaves) and at its end, so
    a trial that failed or was stopped and then resumed reports the time of all its runs."""
    script = tmp_path / "recipe.py"
    script.write_text("import json, pathlib, sys, time\n"
                      "run = pathlib.Path(sys.argv[2])\n"
                      "time.sleep(0.6)\n"
                      f"print('heartbeat', json.loads((run / {TIME_FILE!r}).read_text())['segments'])\n"
                      "sys.exit(int(sys.argv[1]))\n")
    run_dir = tmp_path / "trial"
    with pytest.raises(RuntimeError, match="exited with code 3"):
        run_trial_process(script, ["3", str(run_dir)], run_dir, heartbeat=0.1)
    first = json.loads((run_dir / TIME_FILE).read_text())["segments"]
    assert len(first) == 1 and first[0] >= 0.6 and not (run_dir / DONE_FILE).exists()
    heartbeat = (run_dir / "trial.log").read_text().split("heartbeat [")[1].split("]")[0]
    assert 0.0 < float(heartbeat) < first[0]  # written while the recipe still ran
    total = run_trial_process(script, ["0", str(run_dir)], run_dir, heartbeat=0.1)
    done = json.loads((run_dir / DONE_FILE).read_text())
    assert done["segments"][0] == first[0] and done["segments"][1] >= 0.6
    assert total == trial_seconds(run_dir) == pytest.approx(sum(done["segments"]))


def test_ctrl_c_on_a_sweep_says_so_and_exits_non_zero(tmp_path, monkeypatch, capsys):
    """Tune answers Ctrl-C by stopping its trials and returning; the sweep then says how many are unfinished and
    exits 130, without a summary (here Tune's fit stops before any trial ran, as on an early Ctrl-C)."""
    import importlib.util

    from ray import tune

    from edl_torchrl.studies import sweep

    class StoppedTuner:
        def __init__(self, *args, **kwargs):
            pass

        def fit(self):
            return None

    monkeypatch.setattr(sweep, "connect_ray", lambda *args: 2.0)
    monkeypatch.setattr(tune, "Tuner", StoppedTuner)
    spec = importlib.util.spec_from_file_location("sweep_recipe", sweep.RECIPES_DIR / "sweep.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    with pytest.raises(SystemExit) as done:
        recipe.main(["run", "reverse_mi", "--seeds", "0", "1", "--out", str(tmp_path / "s"), "--", *TINY_MI])
    assert done.value.code == 130
    err = capsys.readouterr()
    assert "sweep: interrupted with 2 of 2 trials unfinished (seed=0; seed=1); rerun the same command" in err.err
    assert "summary" not in err.out and not (tmp_path / "s" / "summary.md").exists()


def test_a_summary_lists_each_seed_s_skills_reaching_their_goals(tmp_path):
    """Per seed: live skills (the evaluated ones), the first epoch all reach, the last epoch's count, how
    often the window fell short, and the trial's wall time; a seed whose skills never all reach says so."""
    spec = SweepSpec("edl_whole_maze", seeds=(0, 1), extra=("--epochs", "3"))
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "sweep.json").write_text(json.dumps(spec.to_json()))
    curves = {0: ([1, 3, 3], [[0.0] * 3, [1.0] * 3, [1.0] * 3]),       # 3 live skills, all reach from epoch 2
              1: ([1, 1, 2], [[0.9, 0.0, 0.0, 0.0]] * 3)}              # 4 live skills, never all
    for trial in plan_trials(spec, tmp_path / "s"):
        reaching, success = curves[trial.seed]
        trial.run_dir.mkdir(parents=True)
        (trial.run_dir / "metrics.json").write_text(json.dumps({"per_epoch": {
            "skills_reaching_goal": reaching, "skill_goal_success": success, "cell_coverage": [0.5, 0.6, 0.7]}}))
        done = {"seconds": 1500.0} if trial.seed == 0 else {}   # seed 1's record predates the wall time
        (trial.run_dir / DONE_FILE).write_text(json.dumps(done))
    summary = summarize_sweep(tmp_path / "s", window=(2, 3)).read_text()
    assert "| default | 0 | 3 | 2 | 3/3 | 0 (3) | 0.700 (0.600) | 25 |" in summary
    assert "| default | 1 | 4 | never | 2/4 | 2 (1) | 0.700 (0.600) | — |" in summary
    assert "| run_minutes | 25 [25, 25] (1) |" in summary


def test_ctrl_c_on_a_command_running_sweeps_prints_the_sweep_s_line_once(capsys):
    """``recipes/paper.py`` and ``recipes/downstream_study.py`` run sweeps under ``run_main``: an interrupted sweep's
    line is printed as it is, not wrapped in a second "interrupted ...; rerun" (exit status 130)."""
    from edl_torchrl.cli import run_main
    from edl_torchrl.studies.sweep import SweepInterrupted

    def main():
        raise SweepInterrupted("interrupted with 1 of 2 trials unfinished (seed=0); rerun the same command to resume")

    with pytest.raises(SystemExit) as exit_:
        run_main(main, argv=[])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 130 and err.endswith(": interrupted with 1 of 2 trials unfinished (seed=0); rerun the "
                                                    "same command to resume") and err.count("rerun") == 1
