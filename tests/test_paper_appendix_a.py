"""Figure 6 (Appendix A) is exact: the computed reward maps equal the appendix's closed forms."""
import math

import pytest
import torch

from edl_torchrl.paper.appendix_a import GRID, closed_forms, forward_rewards, reverse_rewards, visitation


def test_reward_maps_match_the_closed_forms():
    rho, values = visitation(), closed_forms()
    reverse, forward = reverse_rewards(rho), forward_rewards(rho)
    visited = rho.sum(0) > 0
    assert visited.sum() == 7 and torch.allclose(rho.sum((1, 2)), torch.ones(2, dtype=torch.float64))
    # tiles only one skill visits: log 2 for it, -inf (reverse) / ~log(eps) (forward) for the other
    assert reverse[0, 3, 1] == pytest.approx(values["known_only_this_skill"]) == pytest.approx(math.log(2))
    assert reverse[1, 3, 1] == -math.inf
    assert forward[1, 3, 1] == pytest.approx(values["only_the_other_skill_forward"])
    # the centre, shared equally: 0 for both; the unequally shared tile (2, 3) in between
    assert reverse[:, 3, 3].tolist() == pytest.approx([0.0, 0.0], abs=1e-12)
    assert reverse[0, 3, 2] == pytest.approx(values["unequal_this_skill_more"]) == pytest.approx(math.log(4 / 3))
    assert reverse[1, 3, 2] == pytest.approx(values["unequal_this_skill_less"]) == pytest.approx(math.log(2 / 3))
    # the appendix's point: exactly 0 on every novel tile, in both forms (forward up to its eps)
    assert torch.equal(reverse[:, ~visited], torch.zeros(2, int((~visited).sum()), dtype=torch.float64))
    assert forward[:, ~visited].abs().max() < 1e-12
    # Bayes with a uniform prior: where both are finite the two forms agree
    finite = torch.isfinite(reverse)
    assert torch.allclose(reverse[finite], forward[finite], atol=1e-6)
    assert reverse.shape == (2, GRID, GRID)
