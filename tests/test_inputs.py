"""Bad input is refused before any work, with one line naming what is wrong (and the file, for files)."""
import importlib
import inspect
import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from edl_torchrl.cli import FLAGS, RECIPES, RecipeArgumentError, recipe_parser
from edl_torchrl.envs import PointMazeEnv, get_maze
from edl_torchrl.eval import plot_skills, skill_colors
from edl_torchrl.stages import load_states, save_states
from edl_torchrl.utils import CorruptFileError


def test_truncated_memmap_is_refused_naming_the_file(tmp_path):
    save_states(TensorDict(observation=torch.randn(64, 2), batch_size=[64]), tmp_path / "explore")
    file = tmp_path / "explore" / "observation.memmap"
    file.write_bytes(file.read_bytes()[:100])
    with pytest.raises(CorruptFileError, match=r"observation.memmap holds 100 bytes.*\[64, 2\].*delete"):
        load_states(tmp_path / "explore")
    assert file.stat().st_size == 100  # not regrown on disk


def test_actions_of_the_wrong_shape_are_refused():
    env = PointMazeEnv("square", num_envs=4, seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match=r"actions of shape \[4, 2\].*got \[4, 3\]"):
        env.step(td.set("action", torch.zeros(4, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(td.set("action", torch.full((4, 2), float("nan"))))


def test_one_flag_name_one_meaning():
    """A flag name sets the same idea in every recipe: the same field name of a config (or, for --epochs,
    --maze and --adam, the same idea in the config each recipe has), the same help and type everywhere."""
    by_name = {}
    for flag in FLAGS:
        by_name.setdefault(flag.name, set()).add((flag.field, flag.help))
    assert all(len(meanings) == 1 for meanings in by_name.values()), {n: m for n, m in by_name.items() if len(m) > 1}
    for name in RECIPES:
        parser = recipe_parser(name)
        dests = [a.dest for a in parser._actions]  # noqa: SLF001 - inspecting our own parsers
        assert len(dests) == len(set(dests)), name
    helps = {}
    for name in RECIPES:
        for action in recipe_parser(name)._actions:  # noqa: SLF001
            if action.option_strings:
                helps.setdefault(action.option_strings[0], set()).add(type(action).__name__)
    assert all(len(kinds) == 1 for kinds in helps.values())


def test_modules_are_named_apart_from_their_functions():
    """The package attribute ``stages.learning`` is the module, not shadowed by an exported function."""
    stages = importlib.import_module("edl_torchrl.stages")
    for module_name, function in (("learning", "learn"), ("discovery", "discover")):
        assert inspect.ismodule(getattr(stages, module_name)), f"edl_torchrl.stages.{module_name} is not a module"
        assert callable(getattr(stages, function)) and getattr(stages, function) is getattr(
            getattr(stages, module_name), function)
    import edl_torchrl.stages.learning as learning  # noqa: PLC0415 - the binding the issue reported

    assert inspect.ismodule(learning)


def test_skill_colours_follow_code_ids():
    """skills.png, centroids.png and partition.png colour code k alike, also when code 1 is dead."""
    maze = get_maze("square")
    positions = torch.zeros(2, 1, 3, 2)
    ax = plot_skills(maze, positions, skill_ids=[0, 2], num_colors=3)
    colors = ax.collections[-1].get_colors()
    expected = skill_colors(3)[[0, 2]]
    assert np.allclose(colors[:, :3], expected[:, :3])


def test_run_config_is_json(tmp_path):
    from edl_torchrl.stages import StageRunner

    runner = StageRunner(tmp_path / "r", {"recipe": "x", "seed": 1})
    assert json.loads((tmp_path / "r" / "config.json").read_text())["run"] == {"recipe": "x", "seed": 1}
    assert runner.stage("one", lambda: 3) == 3 and runner.stage("one", lambda: 4, load=lambda: 5) == 5


def test_every_stage_config_field_has_a_flag():
    """Each field of the stage configs is set by a flag (a hand-named one of FLAGS, or its generated
    ``--<config>-<field>``), or is one the recipes set themselves (NOT_FLAGS, each with its reason)."""
    import dataclasses

    from edl_torchrl.cli import FIELD_FLAG_PREFIX, NOT_FLAGS, _config_classes, all_flags, build_config, check_args

    for config in FIELD_FLAG_PREFIX:
        flagged = {f.field for f in all_flags() if f.config == config}
        unflagged = [f.name for f in dataclasses.fields(_config_classes()[config])
                     if f.name not in flagged and (config, f.name) not in NOT_FLAGS]
        assert unflagged == [], (config, unflagged)
    args = check_args("edl", ["--learn-entropy-coeff", "0.05", "--no-learn-normalize-advantage",
                              "--discover-hidden-sizes", "64", "64", "--learn-final-bootstrap", "never"])
    learn, discover = build_config(args, "LearnConfig"), build_config(args, "DiscoverConfig")
    assert (learn.entropy_coeff, learn.normalize_advantage, learn.final_bootstrap) == (0.05, False, "never")
    assert discover.hidden_sizes == (64, 64)
    # unset, a generated flag leaves the config's (or the recipe's) default alone
    from edl_torchrl.stages import DiscoverConfig, LearnConfig

    untouched = check_args("edl", [])
    assert build_config(untouched, "LearnConfig") == LearnConfig()
    assert build_config(untouched, "DiscoverConfig") == DiscoverConfig()
    assert "transitions in the buffer before the first update" in " ".join(recipe_parser("metra").format_help().split())


def test_a_hand_named_flag_also_answers_to_its_fields_name():
    """``--batch-episodes`` sets ``LearnConfig.num_envs``, so ``--learn-num-envs`` does too (and the sweep grid
    takes either); a switch that sets its field to False keeps its one name."""
    from edl_torchrl.cli import build_config, check_args

    by_hand = check_args("edl", ["--batch-episodes", "7", "--vqvae-iterations", "30", "--compile-ppo"])
    by_field = check_args("edl", ["--learn-num-envs", "7", "--discover-num-iterations", "30", "--learn-compile"])
    for config in ("LearnConfig", "DiscoverConfig"):
        assert build_config(by_hand, config) == build_config(by_field, config)
    assert build_config(by_field, "LearnConfig").num_envs == 7 and build_config(by_field, "LearnConfig").compile
    smm = check_args("smm", ["--smm-num-envs", "4", "--smm-epochs", "2"])
    assert (build_config(smm, "SMMConfig").num_envs, build_config(smm, "SMMConfig").epochs) == (4, 2)
    with pytest.raises(RecipeArgumentError):
        check_args("smm", ["--smm-separate-policies"])  # would read the wrong way round: only --shared-policy


def test_a_sweep_grid_takes_a_generated_flag(tmp_path):
    from edl_torchrl.studies.sweep import SweepError, SweepSpec, parse_grid, plan_trials

    spec = SweepSpec(recipe="edl", seeds=(0,), grid=parse_grid(["learn-entropy-coeff=0.01,0.05"]))
    trials = plan_trials(spec, tmp_path / "sweep")
    assert [t.argv[t.argv.index("--learn-entropy-coeff") + 1] for t in trials] == ["0.01", "0.05"]
    with pytest.raises(SweepError):
        plan_trials(SweepSpec(recipe="edl", seeds=(0,), grid=parse_grid(["learn-no-such-field=1,2"])), tmp_path / "x")


def test_a_sweep_grid_names_a_setting_by_its_field(tmp_path):
    """``--grid lr=...`` on an MI recipe sets LearnConfig.lr (its one ``lr`` field); where two configs have
    the field (EDL: the Learn and the Discover stage's ``lr``) the key is refused, naming both flags."""
    from edl_torchrl.studies.sweep import SweepError, SweepSpec, parse_grid, plan_trials

    trials = plan_trials(SweepSpec(recipe="reverse_mi", seeds=(0,), grid=parse_grid(["lr=1e-4,3e-4"]),
                                   extra=("--epochs", "1")), tmp_path / "mi")
    assert [t.argv[t.argv.index("--learn-lr") + 1] for t in trials] == ["1e-4", "3e-4"]
    assert trials[0].run_dir.parent.name == "learn-lr-1e-4"
    with pytest.raises(SweepError, match="--learn-lr, --discover-lr"):
        plan_trials(SweepSpec(recipe="edl", seeds=(0,), grid=parse_grid(["lr=1e-4,3e-4"])), tmp_path / "edl")
