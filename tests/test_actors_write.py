"""TensorModule / TensorValueOperator: the same outputs as the stock TensorDictModule / ValueOperator."""
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import ValueOperator

from edl_torchrl.modules import TensorModule, TensorValueOperator, make_beta_actor, make_value_critic


def _td(n=5):
    g = torch.Generator().manual_seed(0)
    return TensorDict(observation=torch.randn(n, 2, generator=g), skill=torch.randn(n, 3, generator=g), batch_size=[n])


def _two_heads():
    net = torch.nn.Linear(5, 2)
    return lambda o, s: tuple(net(torch.cat([o, s], -1)).chunk(2, -1))


def test_direct_write_matches_stock_module():
    fwd = _two_heads()
    keys = dict(in_keys=["observation", "skill"], out_keys=["a", ("nested", "b")])
    fast, stock = TensorModule(fwd, **keys)(_td()), TensorDictModule(fwd, **keys)(_td())
    assert set(fast.keys(True, True)) == set(stock.keys(True, True))
    for key in stock.keys(True, True):
        torch.testing.assert_close(fast.get(key), stock.get(key))


def test_direct_write_skips_placeholder_keys_and_checks_counts():
    out = TensorModule(_two_heads(), in_keys=["observation", "skill"], out_keys=["_", "b"])(_td())
    assert "_" not in out.keys() and "b" in out.keys()
    module = TensorModule(_two_heads(), in_keys=["observation", "skill"], out_keys=["a"])
    try:
        module(_td())
    except RuntimeError as err:
        assert "out_keys" in str(err)
    else:
        raise AssertionError("a count mismatch must raise")


def test_builders_use_direct_write():
    critic = make_value_critic(5, (8,), in_keys=("observation", "skill"))
    assert isinstance(critic, TensorValueOperator) and isinstance(critic, ValueOperator)
    stock = ValueOperator(critic.module, in_keys=["observation", "skill"])
    torch.testing.assert_close(critic(_td()).get("state_value"), stock(_td()).get("state_value"))
    actor = make_beta_actor(2, 3, (8,))
    assert isinstance(actor.module[0], TensorModule)
    td = actor(_td())
    assert td.get("action").shape == (5, 2) and td.get("action_log_prob").shape == (5,)
