"""FusedClipPPOLoss == ClipPPOLoss: outputs, gradients, normaliser statistics, Adam steps, options, errors."""
import copy

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, RunningValueNorm, TanhNormal
from torchrl.objectives import ClipPPOLoss

from edl_torchrl.modules import make_beta_actor, make_value_critic
from edl_torchrl.objectives import FusedClipPPOLoss
from edl_torchrl.stages import LearnConfig, make_ppo_loss

STAGE_KWARGS = dict(clip_epsilon=0.2, entropy_coeff=0.025 / 2, critic_coeff=0.5, loss_critic_type="l2",
                    normalize_advantage=False, functional=False, log_explained_variance=False)
SETTINGS = {  # name: (hidden, skill dim, antigoal in the critic)
    "2x128": ((128, 128), 10, False),
    "3x128_antigoal": ((128, 128, 128), 16, True),
}


def _nets(setting: str, normalize: bool = False, seed: int = 0):
    hidden, skill_dim, antigoal = SETTINGS[setting]
    torch.manual_seed(seed)
    keys = ("observation", "skill", "antigoal") if antigoal else ("observation", "skill")
    actor = make_beta_actor(2, skill_dim, hidden, normalize_inputs=normalize)
    critic = make_value_critic(2 + skill_dim + 2 * antigoal, hidden, in_keys=keys, normalize_inputs=normalize)
    return actor, critic


def _batch(setting: str, actor, n: int = 96, log_prob_noise: float = 0.05, seed: int = 1) -> TensorDict:
    """Actions of ``actor`` with their log-probs shifted by N(0, noise): ratios near 1 (0.05) or far (1.5)."""
    _, skill_dim, antigoal = SETTINGS[setting]
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(observation=torch.rand(n, 2, generator=g) * 4 - 0.5,
                    skill=F.one_hot(torch.randint(0, skill_dim, (n,), generator=g), skill_dim).float(),
                    batch_size=[n])
    if antigoal:
        td["antigoal"] = torch.rand(n, 2, generator=g) * 4
    frozen = copy.deepcopy(actor).eval()
    torch.manual_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        frozen(td)
    td = td.exclude("concentration1", "concentration0")
    td["action_log_prob"] = td["action_log_prob"] + log_prob_noise * torch.randn(n, generator=g)
    td["advantage"] = torch.randn(n, 1, generator=g)
    td["value_target"] = torch.randn(n, 1, generator=g)
    td["state_value"] = td["value_target"] + 0.5 * torch.randn(n, 1, generator=g)
    return td


def _pair(actor, critic, **kwargs):
    kwargs = {**STAGE_KWARGS, **kwargs}
    reference = ClipPPOLoss(copy.deepcopy(actor), copy.deepcopy(critic), **kwargs)
    fused = FusedClipPPOLoss(copy.deepcopy(actor), copy.deepcopy(critic), **kwargs)
    return reference, fused


def _loss(out: TensorDict) -> torch.Tensor:
    return sum(value for key, value in out.items() if key.startswith("loss_"))


def _compare(reference, fused, td, train: bool = True):
    """Run both losses on ``td``, backpropagate, and check outputs, gradients and buffers; returns the outputs."""
    outputs = []
    for loss in (reference, fused):
        loss.train(train)
        out = loss(td.clone())
        _loss(out).backward()
        outputs.append(out)
    ref_out, fused_out = outputs
    assert list(fused_out.keys()) == list(ref_out.keys())
    assert fused_out.batch_size == ref_out.batch_size == torch.Size([])
    for key in ref_out.keys():
        torch.testing.assert_close(fused_out[key], ref_out[key], rtol=1e-6, atol=1e-6, msg=key)
        assert fused_out[key].requires_grad == ref_out[key].requires_grad, key
    ref_params = dict(reference.named_parameters())
    for name, param in fused.named_parameters():
        assert param.grad is not None, name
        torch.testing.assert_close(param.grad, ref_params[name].grad, rtol=1e-5, atol=1e-6, msg=name)
    ref_state = reference.state_dict()
    assert list(fused.state_dict()) == list(ref_state)
    for name, value in fused.state_dict().items():
        torch.testing.assert_close(value, ref_state[name], rtol=0, atol=0, msg=name)
    return ref_out


@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("normalize", [False, True], ids=["plain", "normalizer"])
@pytest.mark.parametrize("clipped", [False, True], ids=["ratios_near_1", "clip_active"])
def test_losses_gradients_and_buffers_match_clip_ppo_loss(setting, normalize, clipped):
    actor, critic = _nets(setting, normalize)
    reference, fused = _pair(actor, critic)
    td = _batch(setting, actor, log_prob_noise=1.5 if clipped else 0.05)
    out = _compare(reference, fused, td)
    if clipped:
        assert out["clip_fraction"] > 0.5 and out["max_ratio"] > 2.0
    else:
        assert out["clip_fraction"] < 0.2
    if normalize:  # both updated their running statistics (train mode) with the same batch
        normalizer = fused.critic_network.module.normalizer
        assert normalizer.count.item() == pytest.approx(96 + 0.01)
        assert normalizer.running_sum[-1].item() != 0.0


def test_eval_mode_leaves_the_normalizer_frozen():
    actor, critic = _nets("2x128", normalize=True)
    reference, fused = _pair(actor, critic)
    _compare(reference, fused, _batch("2x128", actor), train=False)
    assert fused.actor_network.module[0].module.body.normalizer.count.item() == pytest.approx(0.01)


@pytest.mark.parametrize("options", [
    dict(entropy_coeff=0.01, critic_coeff=1.0, loss_critic_type="smooth_l1", log_explained_variance=True),
    dict(clip_epsilon=(0.1, 0.3)),
    dict(clip_value=0.1),
    dict(normalize_advantage=True),
    dict(max_importance_ratio=1.5),
    dict(entropy_bonus=False, loss_critic_type="l1"),
    dict(separate_losses=True),
    dict(advantage_norm="value_norm"),
], ids=["torchrl_defaults", "asymmetric_clip", "value_clip", "normalize_advantage", "max_ratio", "l1_no_entropy",
        "separate_losses", "advantage_norm"])
def test_supported_options_match_clip_ppo_loss(options):
    actor, critic = _nets("2x128")
    if options.get("advantage_norm") == "value_norm":  # return statistics already accumulated
        norm = RunningValueNorm()
        norm.update(3.0 * torch.randn(200, 1, generator=torch.Generator().manual_seed(0)))
        options = dict(advantage_norm=norm)
    reference, fused = _pair(actor, critic, **options)
    out = _compare(reference, fused, _batch("2x128", actor, log_prob_noise=1.0))
    if "clip_value" in options:
        assert 0 < out["value_clip_fraction"] < 1
    if options.get("log_explained_variance"):
        assert "explained_variance" in out.keys()


def test_without_critic_and_with_custom_keys():
    actor, _ = _nets("2x128")
    reference, fused = _pair(actor, None, critic_coeff=0.0)
    td = _batch("2x128", actor, log_prob_noise=1.0)
    assert "loss_critic" not in _compare(reference, fused, td).keys()
    actor, critic = _nets("2x128")
    reference, fused = _pair(actor, critic)
    for loss in (reference, fused):
        loss.set_keys(advantage="adv", value_target="target")
    renamed = td.rename_key_("advantage", "adv").rename_key_("value_target", "target")
    _compare(reference, fused, renamed)


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_ppo_steps_from_identical_weights_give_identical_parameters(setting):
    """The stage's loss factory and optimiser: a few Adam steps (normaliser on) with each implementation."""
    actor, critic = _nets(setting, normalize=True)
    losses = {name: make_ppo_loss(copy.deepcopy(actor), copy.deepcopy(critic), LearnConfig(ppo_loss=name))
              for name in ("torchrl", "fused")}
    assert type(losses["torchrl"]) is ClipPPOLoss and type(losses["fused"]) is FusedClipPPOLoss
    initial = {k: v.clone() for k, v in losses["fused"].state_dict().items()}
    batches = [_batch(setting, actor, n=64, log_prob_noise=0.5, seed=s) for s in range(6)]
    for name, loss in losses.items():
        loss.train()
        optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3, eps=1e-3)
        for td in batches:
            _loss(loss(td)).backward()
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
    ref_state = losses["torchrl"].state_dict()
    for name, value in losses["fused"].state_dict().items():
        torch.testing.assert_close(value, ref_state[name], rtol=1e-5, atol=1e-6, msg=name)
    moved = max((value - initial[name]).abs().max().item() for name, value in ref_state.items())
    assert moved > 1e-2  # the parameters did change


def test_state_dict_deepcopy_and_dtype_follow_clip_ppo_loss():
    actor, critic = _nets("2x128", normalize=True)
    reference, fused = _pair(actor, critic)
    with torch.no_grad():
        for value in reference.parameters():
            value.add_(0.01 * torch.randn_like(value))
    fused.load_state_dict(reference.state_dict())  # checkpoints are interchangeable
    clone = copy.deepcopy(fused)  # its networks, not the original's, run in the copy
    with torch.no_grad():
        for value in fused.parameters():
            value.zero_()
    td = _batch("2x128", actor)
    _compare(reference, clone, td)
    double = copy.deepcopy(clone).to(torch.float64)
    out = double(td.apply(lambda t: t.double() if t.is_floating_point() else t))
    assert out["loss_objective"].dtype == torch.float64


def test_bad_constructor_arguments_raise():
    actor, critic = _nets("2x128")
    with pytest.raises(ValueError, match="functional=False"):
        FusedClipPPOLoss(actor, critic)  # ClipPPOLoss's default functional=True
    with pytest.raises(ValueError, match="reduction"):
        FusedClipPPOLoss(actor, critic, functional=False, reduction="sum")
    with pytest.raises(ValueError, match="entropy_coeff"):
        FusedClipPPOLoss(actor, critic, functional=False, entropy_coeff={"action": 0.01})
    tanh_actor = ProbabilisticActor(
        TensorDictModule(torch.nn.Sequential(MLP(in_features=12, out_features=4), NormalParamExtractor()),
                         in_keys=["observation", "skill"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], distribution_class=TanhNormal, return_log_prob=True)
    with pytest.raises(TypeError, match="ScaledBeta"):
        FusedClipPPOLoss(tanh_actor, critic, functional=False)
    with pytest.raises(TypeError, match="critic"):
        FusedClipPPOLoss(actor, critic.module, functional=False)
    with pytest.raises(ValueError, match="ppo_loss"):
        LearnConfig(ppo_loss="fast")


def test_bad_inputs_raise():
    actor, critic = _nets("2x128")
    _, fused = _pair(actor, critic)
    td = _batch("2x128", actor)
    with pytest.raises(KeyError, match="advantage"):
        fused(td.exclude("advantage"))
    with pytest.raises(KeyError, match="value_target"):
        fused(td.exclude("value_target"))
    with pytest.raises(ValueError, match="loss masks"):
        fused(td.clone().set("shifted_valid", torch.ones(96, dtype=torch.bool)))
    with pytest.raises(ValueError, match="outer product"):
        fused(td.clone().set("advantage", td["advantage"].squeeze(-1)))
    with pytest.raises(RuntimeError, match="requires grad"):
        fused(td.clone().set("action_log_prob", td["action_log_prob"].requires_grad_()))


def test_make_ppo_loss_names_the_torchrl_switch_for_unsupported_actors():
    net = TensorDictModule(lambda o, s: (torch.cat([o, s], -1)[..., :2], torch.ones(o.shape[:-1] + (2,))),
                           in_keys=["observation", "skill"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(net, in_keys=["loc", "scale"], distribution_class=TanhNormal, return_log_prob=True)
    critic = make_value_critic(5, (8,))
    with pytest.raises(TypeError, match='ppo_loss="torchrl"'):
        make_ppo_loss(actor, critic, LearnConfig())
    assert type(make_ppo_loss(actor, critic, LearnConfig(ppo_loss="torchrl"))).__name__ == "ClipPPOLoss"
