"""ReLU for networks that may go through ``torch.compile``: the backward reads the saved output.

Traced by ``torch.compile``, PyTorch's own ReLU saves a boolean mask ``out <= 0`` for its backward. The
kernel Inductor writes for the CPU to store it is slow: on torch 2.13, with AVX-512 or AVX2 code, about
20x eager's time for a ``[2, 128, 128]`` mask, more than the matmul before it. Here the backward is
``grad * sign(out)``, computed from the float output, which the next layer saves anyway, so no boolean
tensor is stored. The gradient equals ReLU's: 1 where the output is positive, 0 elsewhere.

Eager calls (not compiling) run ``torch.relu`` itself, so eager code pays nothing for this.
"""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["MaskFreeReLU", "mask_free_relu"]


class _ReLUFromOutput(torch.autograd.Function):
    """ReLU whose backward is ``grad * sign(out)`` from the saved output (no boolean mask)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        out = torch.relu(x)
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (out,) = ctx.saved_tensors
        return grad * out.sign()


def mask_free_relu(x: torch.Tensor) -> torch.Tensor:
    """``relu(x)``; while ``torch.compile`` traces it, with a backward that stores no boolean mask."""
    if torch.compiler.is_compiling():
        return _ReLUFromOutput.apply(x)
    return torch.relu(x)


class MaskFreeReLU(nn.ReLU):
    """``nn.ReLU`` (a subclass, so type checks and state dicts are unchanged) through :func:`mask_free_relu`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return mask_free_relu(x)
