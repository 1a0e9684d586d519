"""Appendix A / Figure 6: what the MI rewards pay for known and novel states, computed exactly.

A 7 x 7 gridworld with the start at the centre tile and two skills with fixed state-visitation
distributions rho(s|z): skill 0 walks from the centre to the left edge, skill 1 to the right edge; both
visit the centre equally, and skill 1 also passes once through a tile of skill 0's path (an unequally
shared tile). With perfect density estimation (the visitation distributions themselves) and a uniform
skill prior over N = 2 skills:

* reverse form: r(s, z) = log rho(z|s) + log N, with rho(z|s) = rho(s|z) / sum_i rho(s|z_i) where any skill
  visits s, and rho(z|s) = 1/N on tiles no skill visits;
* forward form: r(s, z) = log[rho(s|z) / sum_i rho(s|z_i)] + log N, densities regularised by eps.

Both give log N on a tile only z visits, 0 on equally shared tiles and, the point of the appendix,
exactly 0 (reverse) or 0 + O(eps) (forward) on every tile nobody visits: a skill earns more by staying
where it is distinguishable than by exploring.
"""
from __future__ import annotations

import math

import torch

__all__ = ["GRID", "START", "visitation", "reverse_rewards", "forward_rewards", "closed_forms"]

GRID = 7
START = (3, 3)
#: visits per tile (x, y) of each skill (7 each): skill 0 left, skill 1 right, skill 1 once over (2, 3)
_VISITS = (
    {(3, 3): 2, (2, 3): 2, (1, 3): 2, (0, 3): 1},
    {(3, 3): 2, (4, 3): 2, (5, 3): 1, (6, 3): 1, (2, 3): 1},
)


def visitation() -> torch.Tensor:
    """rho(s|z) ``[2, GRID, GRID]`` (indexed [z, y, x]), each skill's visits normalised to sum 1."""
    rho = torch.zeros(len(_VISITS), GRID, GRID, dtype=torch.float64)
    for z, visits in enumerate(_VISITS):
        for (x, y), count in visits.items():
            rho[z, y, x] = count
        rho[z] /= rho[z].sum()
    return rho


def reverse_rewards(rho: torch.Tensor) -> torch.Tensor:
    """log rho(z|s) + log N ``[N, GRID, GRID]`` (-inf where only another skill goes; 0 where nobody goes)."""
    n = rho.shape[0]
    total = rho.sum(0, keepdim=True)
    posterior = torch.where(total > 0, rho / total.clamp_min(1e-300), torch.full_like(rho, 1.0 / n))
    return posterior.log() + math.log(n)


def forward_rewards(rho: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """log[(rho(s|z) + eps) / sum_i (rho(s|z_i) + eps)] + log N ``[N, GRID, GRID]``."""
    n = rho.shape[0]
    density = rho + eps
    return (density / density.sum(0, keepdim=True)).log() + math.log(n)


def closed_forms(eps: float = 1e-8) -> dict[str, float]:
    """The appendix's values for the tiles of this gridworld (what Figure 6 shows, as numbers)."""
    rho = visitation()
    own0, shared, novel = rho[0, 3, 1], rho[0, 3, 3], 0.0
    unequal0, unequal1 = rho[0, 3, 2], rho[1, 3, 2]
    return {
        "known_only_this_skill": math.log(2.0),           # e.g. (1, 3) for skill 0
        "shared_equally": 0.0,                            # the centre
        "novel": novel,                                   # every unvisited tile, both forms (forward: up to eps)
        "unequal_this_skill_more": math.log(2 * unequal0 / (unequal0 + unequal1)),
        "unequal_this_skill_less": math.log(2 * unequal1 / (unequal0 + unequal1)),
        "only_the_other_skill_reverse": -math.inf,
        "only_the_other_skill_forward": math.log(2 * eps / (float(own0) + 2 * eps)),
        "shared_tile_visitation": float(shared),
    }
