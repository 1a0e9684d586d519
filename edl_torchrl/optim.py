"""Optimisers: the one Adam factory of the library, in the original code's form or torch's.

The original code's Adam (its ``SharedAdam``) adds eps to the *uncorrected* square root of the second
moment, the "epsilon hat" form of Kingma & Ba's efficient variant::

    p <- p - lr * sqrt(1 - beta2^t) / (1 - beta1^t) * m_t / (sqrt(v_t) + eps)

``torch.optim.Adam`` adds eps after bias correction, ``m_hat / (sqrt(v_hat) + eps)``. The two agree
when torch's eps at step t is ``eps / sqrt(1 - beta2^t)`` (about 32 x eps at t = 1, 1.3 x eps at
t = 1000), which is how :class:`AdamEpsHat` runs: torch's (fused) Adam with that eps each step. With
the RL learners' eps = 1e-3 and policy gradients of ~1e-4 per element, the original's first ~1000 steps
move the parameters several times less than torch's: a warm-up that keeps the policy's entropy up.
"""
from __future__ import annotations

import math
from collections.abc import Iterable

import torch

__all__ = ["ADAM_FORMS", "AdamEpsHat", "make_adam"]

#: ``make_adam(form=...)`` choices: "original" (eps before bias correction, the original code's RL
#: optimisers) and "torch" (``torch.optim.Adam``).
ADAM_FORMS = ("original", "torch")


class AdamEpsHat(torch.optim.Adam):
    """``torch.optim.Adam`` with eps added before bias correction (the original code's form).

    Same arguments as ``torch.optim.Adam``; ``eps`` is the original's eps. Each step sets the group's
    torch eps to ``eps / sqrt(1 - beta2^t)``, so the fused and foreach kernels still run. The step
    count t lives in the param group (``"eps_hat_step"``), so it travels with ``state_dict()``; like
    the original, it assumes every step updates all parameters of a group (a parameter without a
    gradient at some step would later be updated with a slightly different eps).
    """

    def __init__(self, params: Iterable, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-3, **kwargs) -> None:
        super().__init__(params, lr=lr, betas=betas, eps=eps, **kwargs)

    def add_param_group(self, param_group: dict) -> None:
        super().add_param_group(param_group)
        group = self.param_groups[-1]
        group.setdefault("eps_hat", group["eps"])
        group.setdefault("eps_hat_step", 0)

    @torch.no_grad()
    def step(self, closure=None):
        for group in self.param_groups:
            group["eps_hat_step"] += 1
            beta2 = group["betas"][1]
            group["eps"] = group["eps_hat"] / math.sqrt(1.0 - beta2 ** group["eps_hat_step"])
        return super().step(closure)


def make_adam(params: Iterable, *, lr: float, eps: float, form: str = "original",
              betas: tuple[float, float] = (0.9, 0.999), fused: bool | None = None) -> torch.optim.Adam:
    """Adam over ``params`` (tensors or param-group dicts; parameters without ``requires_grad`` are
    dropped) in the ``form`` of :data:`ADAM_FORMS`, with torch's fused kernel where it exists
    (several times less per-step overhead for the library's small networks; same update rule)."""
    if form not in ADAM_FORMS:
        raise ValueError(f"Adam form must be one of {ADAM_FORMS}, got {form!r}")
    groups = list(params)
    if groups and isinstance(groups[0], dict):
        groups = [{**g, "params": [p for p in g["params"] if p.requires_grad]} for g in groups]
    else:
        groups = [p for p in groups if p.requires_grad]
    optimizer_class = AdamEpsHat if form == "original" else torch.optim.Adam
    if fused is None:
        fused = True
    if fused:
        try:
            return optimizer_class(groups, lr=lr, betas=betas, eps=eps, fused=True)
        except (RuntimeError, TypeError, ValueError):  # a device or dtype without the fused kernel
            pass
    return optimizer_class(groups, lr=lr, betas=betas, eps=eps)
