"""The original code's Adam form (eps before bias correction) against a hand-computed update sequence."""
import copy
import math

import pytest
import torch

from edl_torchrl.optim import ADAM_FORMS, AdamEpsHat, make_adam


def _grads(step: int, shape) -> torch.Tensor:
    g = torch.Generator().manual_seed(100 + step)
    return torch.randn(shape, generator=g, dtype=torch.float64) * 1e-3  # small: below eps, where forms differ


def _hand_adam(p0: torch.Tensor, steps: int, lr: float, eps: float, original: bool, b1=0.9, b2=0.999):
    """Kingma & Ba's update written out in float64: eps on sqrt(v_t) (original) or on sqrt(v_hat_t) (torch)."""
    p, m, v = p0.clone(), torch.zeros_like(p0), torch.zeros_like(p0)
    for t in range(1, steps + 1):
        g = _grads(t, p0.shape)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        if original:
            p = p - lr * math.sqrt(1 - b2 ** t) / (1 - b1 ** t) * m / (v.sqrt() + eps)
        else:
            p = p - lr * (m / (1 - b1 ** t)) / ((v / (1 - b2 ** t)).sqrt() + eps)
    return p


@pytest.mark.parametrize("fused", [False, True])
@pytest.mark.parametrize("form", ADAM_FORMS)
def test_update_sequence_matches_hand_computed(form, fused):
    p0 = torch.linspace(-1, 1, 12, dtype=torch.float64).reshape(3, 4)
    param = torch.nn.Parameter(p0.clone())
    opt = make_adam([param], lr=3e-4, eps=1e-3, form=form, fused=fused)
    assert isinstance(opt, AdamEpsHat) == (form == "original")
    for t in range(1, 41):
        param.grad = _grads(t, p0.shape)
        opt.step()
    expected = _hand_adam(p0, 40, 3e-4, 1e-3, original=form == "original")
    torch.testing.assert_close(param.detach(), expected, rtol=0, atol=1e-12)
    other = _hand_adam(p0, 40, 3e-4, 1e-3, original=form != "original")
    assert (param.detach() - other).abs().max() > 1e-4  # the two forms really differ here


def test_original_form_moves_less_early_and_resumes_from_state_dict():
    p0 = torch.zeros(5, dtype=torch.float64)
    a, b = torch.nn.Parameter(p0.clone()), torch.nn.Parameter(p0.clone())
    original, torch_form = make_adam([a], lr=1e-3, eps=1e-3), make_adam([b], lr=1e-3, eps=1e-3, form="torch")
    a.grad = b.grad = torch.full_like(p0, 1e-4)
    original.step(), torch_form.step()
    assert a.abs().max() < 0.1 * b.abs().max()  # step 1: eps is ~32x larger relative to sqrt(v_hat)
    # a fresh optimizer loaded from the state dict continues the same sequence
    c = torch.nn.Parameter(a.detach().clone())
    resumed = make_adam([c], lr=1e-3, eps=1e-3)
    resumed.load_state_dict(copy.deepcopy(original.state_dict()))  # as from disk: no shared tensors
    for t in range(2, 6):
        a.grad, c.grad = _grads(t, p0.shape), _grads(t, p0.shape)
        original.step(), resumed.step()
    torch.testing.assert_close(c, a, rtol=0, atol=0)
    assert resumed.param_groups[0]["eps_hat_step"] == 5


def test_param_groups_and_bad_form():
    w1, w2 = torch.nn.Parameter(torch.ones(2)), torch.nn.Parameter(torch.ones(2))
    frozen = torch.nn.Parameter(torch.ones(2), requires_grad=False)
    opt = make_adam([{"params": [w1, frozen], "lr": 1e-2}, {"params": [w2], "lr": 1e-3}], lr=1e-3, eps=1e-3)
    assert [len(g["params"]) for g in opt.param_groups] == [1, 1]
    assert [g["eps_hat"] for g in opt.param_groups] == [1e-3, 1e-3]
    with pytest.raises(ValueError, match="original"):
        make_adam([w1], lr=1e-3, eps=1e-3, form="tf")
