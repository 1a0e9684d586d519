"""recipes/smm.py: flags map onto SMMConfig, and a tiny run writes its artifacts."""
import json
import sys
from pathlib import Path

import pytest

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
sys.path.insert(0, str(RECIPES))
import smm as smm_recipe  # noqa: E402


def test_flags_map_onto_the_config():
    default = smm_recipe.make_config(smm_recipe.parse_args(["--maze", "tree"]))
    assert (default.alpha, default.nu_density, default.states_epoch) == (0.1, 1.0, 5)
    assert default.separate_policies and default.sac_loss == "fused" and not default.value_network
    config = smm_recipe.make_config(smm_recipe.parse_args([
        "--epochs", "3", "--num-envs", "1", "--reward-mode", "frozen", "--shared-policy", "--paper-networks",
        "--sac-loss", "torchrl", "--value-network"]))
    assert (config.epochs, config.num_envs, config.reward_mode, config.hidden) == (3, 1, "frozen", (128, 128))
    assert not config.separate_policies and config.sac_loss == "torchrl" and config.value_network
    assert smm_recipe.make_config(smm_recipe.parse_args(["--actor-q", "first"])).actor_q == "first"
    with pytest.raises(ValueError, match="needs sac_loss='torchrl'"):
        smm_recipe.make_config(smm_recipe.parse_args(["--value-network"]))
    with pytest.raises(SystemExit):
        smm_recipe.parse_args(["--epochs", "0"])


def test_tiny_run_writes_buffer_metrics_and_figures(tmp_path):
    out = tmp_path / "smm"
    final = smm_recipe.main(["--maze", "square", "--epochs", "1", "--steps-per-epoch", "200", "--warmup-steps", "100",
                             "--seed", "0", "--out", str(out), "--logger", "none", "--no-progress"])
    for name in ("metrics.json", "states.png", "curves.png", "smm_artifact.json", "smm_modules.pt"):
        assert (out / name).exists(), name
    assert final["num_states"] == 200 and 0 < final["cell_coverage"] <= 1
    assert json.loads((out / "metrics.json").read_text())["evaluation"]["cell_coverage"] == final["cell_coverage"]
