"""SMM explore stage: mixture actor, FusedSACLoss == SACLoss, VAE loss, SMM reward, replay relabelling, runs."""
import copy
import dataclasses
import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torchrl.objectives import SACLoss

from edl_torchrl.modules.sac import SkillMixtureMLP, make_mixture_actor, make_q_critic
from edl_torchrl.modules.vae import VAEDensity
from edl_torchrl.objectives.smm import FusedSACLoss, VAELoss
from edl_torchrl.rewards.smm import SMMReward
from edl_torchrl.stages import SMMArtifact, SMMConfig, SMMLearner, SMMSpeed, explore_random, explore_smm, make_smm_replay_buffer

K = 4


def _transitions(n: int, seed: int = 0, terminated_fraction: float = 0.0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    z = torch.randint(0, K, (n,), generator=g)
    onehot = F.one_hot(z, K).float()
    terminated = torch.rand(n, 1, generator=g) < terminated_fraction
    done = terminated | (torch.rand(n, 1, generator=g) < terminated_fraction)  # truncations bootstrap
    return TensorDict({
        "observation": torch.rand(n, 2, generator=g) * 4, "skill": onehot, "skill_id": z,
        "action": torch.rand(n, 2, generator=g) * 1.9 - 0.95,
        "next": {"observation": torch.rand(n, 2, generator=g) * 4, "skill": onehot, "skill_id": z,
                 "reward": torch.randn(n, 1, generator=g), "done": done, "terminated": terminated},
    }, batch_size=[n])


# ------------------------------------------------------------------------------------------ networks
@pytest.mark.parametrize("compiled", [False, True])
def test_mask_free_relu_has_relus_values_and_gradients(compiled, request):
    from edl_torchrl.modules.activations import MaskFreeReLU, mask_free_relu

    if compiled:
        request.getfixturevalue("cpu_compile")
    x = torch.tensor([[-1.5, 0.0, 2.0], [3.0, -0.1, 0.5]], requires_grad=True)
    weights = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    fn = torch.compile(lambda t: (mask_free_relu(t) * weights).sum()) if compiled else \
        (lambda t: (mask_free_relu(t) * weights).sum())
    (grad,) = torch.autograd.grad(fn(x), x)
    (expected,) = torch.autograd.grad((torch.relu(x) * weights).sum(), x)
    torch.testing.assert_close(grad, expected)
    assert torch.equal(MaskFreeReLU()(x), torch.relu(x)) and isinstance(MaskFreeReLU(), torch.nn.ReLU)


def test_actor_actions_in_range_and_log_std_clamped():
    actor = make_mixture_actor(K)
    td = actor(_transitions(256).exclude("action"))
    assert td["action"].abs().max() <= 0.95
    assert td["action_log_prob"].shape == (256,)
    assert td["scale"].min() >= math.exp(-20) and td["scale"].max() <= math.exp(2) + 1e-5


@pytest.mark.parametrize("routing", ["gather", "dense"])
def test_separate_policies_get_gradients_only_from_their_skill(routing):
    actor = make_mixture_actor(K, separate_policies=True, routing=routing)
    td = _transitions(64).exclude("action")
    td["skill_id"] = torch.tensor([1, 3] * 32)  # skills 0 and 2 unused
    td["skill"] = F.one_hot(td["skill_id"], K).float()
    actor(td)["action"].pow(2).sum().backward()
    mixture = actor.module[0].module.net
    assert isinstance(mixture, SkillMixtureMLP) and mixture.routing == routing
    for weight in list(mixture.weights) + list(mixture.biases):
        assert weight.grad[1].abs().sum() > 0 and weight.grad[3].abs().sum() > 0
        others = torch.cat([weight.grad[k].flatten() for k in (0, 2)])
        assert torch.equal(others, torch.zeros_like(others))


@pytest.mark.parametrize("routing", ["gather", "dense"])
def test_mixture_rows_use_their_own_head(routing):
    net = SkillMixtureMLP(2, 3, K, hidden=(8, 8), routing=routing)
    x = torch.randn(5, 2)
    skills = torch.tensor([0, 3, 1, 3, 3])
    out = net(x, F.one_hot(skills, K).float())
    for row, k in enumerate(skills.tolist()):
        h = x[row]
        for i, (w, b) in enumerate(zip(net.weights, net.biases)):
            h = h @ w[k] + b[k, 0]
            if i < len(net.weights) - 1:
                h = torch.relu(h)
        torch.testing.assert_close(out[row], h)
    with pytest.raises(ValueError, match="one-hot"):
        net(x, torch.zeros(5, 3))
    assert net(x[:0], F.one_hot(skills[:0], K).float()).shape == (0, 3)


def test_gathered_and_dense_mixtures_agree_in_values_and_gradients():
    torch.manual_seed(0)
    gather = SkillMixtureMLP(2, 4, K, hidden=(32, 32, 32), routing="gather")
    dense = copy.deepcopy(gather)
    dense.routing = "dense"
    x, skills = torch.randn(128, 2), F.one_hot(torch.randint(0, K, (128,)), K).float()
    torch.testing.assert_close(gather(x, skills), dense(x, skills))
    gather(x, skills).pow(2).sum().backward()
    dense(x, skills).pow(2).sum().backward()
    for a, b in zip(gather.parameters(), dense.parameters()):
        torch.testing.assert_close(a.grad, b.grad)


@pytest.mark.parametrize("separate", [True, False])
def test_fused_sac_loss_matches_torchrl_sac_loss(separate):
    torch.manual_seed(0)
    actor, qvalue = make_mixture_actor(K, separate_policies=separate), make_q_critic(K)
    reference = SACLoss(actor, qvalue, num_qvalue_nets=2, alpha_init=0.3, fixed_alpha=True, loss_function="l2")
    reference.make_value_estimator(gamma=0.99)
    fused = FusedSACLoss(copy.deepcopy(actor), copy.deepcopy(qvalue), num_qvalue_nets=2, alpha_init=0.3,
                         fixed_alpha=True, loss_function="l2")
    fused.make_value_estimator(gamma=0.99)
    fused.load_state_dict(reference.state_dict())
    with torch.no_grad():  # make the target critics differ from the online ones
        for value in fused.target_qvalue_network_params.values(True, True):
            value.add_(0.01)
        for value in reference.target_qvalue_network_params.values(True, True):
            value.add_(0.01)
    batch = _transitions(64, terminated_fraction=0.3)
    outputs = []
    for loss in (reference, fused):
        torch.manual_seed(1)
        out = loss(batch.clone())
        (out["loss_actor"] + out["loss_qvalue"]).backward()
        outputs.append(out)
    for key in ("loss_actor", "loss_qvalue", "entropy"):
        torch.testing.assert_close(outputs[0][key], outputs[1][key], rtol=1e-5, atol=1e-5)
    ref_grads = dict(reference.named_parameters())
    for name, param in fused.named_parameters():
        torch.testing.assert_close(param.grad, ref_grads[name].grad, rtol=1e-4, atol=1e-6, msg=name)


def test_fused_sac_loss_actor_q_first_uses_only_the_first_critic():
    """``actor_q="first"`` (the reference): the actor loss is alpha log pi - Q1, whatever Q2 says."""
    torch.manual_seed(0)
    actor, qvalue = make_mixture_actor(K), make_q_critic(K)
    losses = {name: FusedSACLoss(copy.deepcopy(actor), copy.deepcopy(qvalue), num_qvalue_nets=2, alpha_init=0.3,
                                 fixed_alpha=True, loss_function="l2", actor_q=name) for name in ("min", "first")}
    state = losses["min"].state_dict()
    losses["first"].load_state_dict(state)
    batch = _transitions(64)
    out = {}
    for name, loss in losses.items():
        loss.make_value_estimator(gamma=0.99)
        torch.manual_seed(1)
        out[name] = loss(batch.clone())
    torch.testing.assert_close(out["min"]["loss_qvalue"], out["first"]["loss_qvalue"])
    assert out["first"]["loss_actor"] < out["min"]["loss_actor"] or torch.equal(
        out["first"]["loss_actor"], out["min"]["loss_actor"])  # Q1 >= min(Q1, Q2)
    with torch.no_grad():  # Q2 far below Q1: the min follows Q2, "first" does not move
        for key, value in losses["first"].qvalue_network_params.items(True, True):
            if key[-1] == "bias" and value.shape[-1] == 1:
                value[1] -= 100.0
                losses["min"].qvalue_network_params.get(key)[1] -= 100.0
    for name, loss in losses.items():
        torch.manual_seed(1)
        out[name + "_shifted"] = loss(batch.clone())
    torch.testing.assert_close(out["first_shifted"]["loss_actor"], out["first"]["loss_actor"])
    assert out["min_shifted"]["loss_actor"] > out["min"]["loss_actor"] + 50
    with pytest.raises(ValueError, match="actor_q"):
        FusedSACLoss(actor, qvalue, actor_q="mean")


def test_fused_sac_loss_follows_the_module_to_a_new_dtype():
    """``.to()`` replaces the parameter tensors; the fused actor path must use the moved ones."""
    loss = FusedSACLoss(make_mixture_actor(K), make_q_critic(K), num_qvalue_nets=2, fixed_alpha=True,
                        loss_function="l2")
    loss.make_value_estimator(gamma=0.99)
    loss = loss.to(torch.float64)
    out = loss(_transitions(8).apply(lambda t: t.double() if t.is_floating_point() else t))
    assert out["loss_actor"].dtype == torch.float64
    out["loss_actor"].backward()
    head = loss.actor_network.module[0].module.net
    assert head.weights[0].dtype == torch.float64 and head.weights[0].grad is not None


def test_fused_sac_loss_rejects_unsupported_networks():
    actor, qvalue = make_mixture_actor(K), make_q_critic(K)
    with pytest.raises(ValueError, match="loss_function"):
        FusedSACLoss(actor, qvalue, loss_function="l1")


# ------------------------------------------------------------------------------------------ VAE / reward
@pytest.mark.parametrize("value_network", [False, True])
def test_leaf_soft_update_equals_torchrls_soft_update(value_network):
    from torchrl.objectives import SoftUpdate

    from edl_torchrl.objectives import LeafSoftUpdate

    extra = dict(value_network=True, sac_loss="torchrl") if value_network else {}
    learner = SMMLearner(SMMConfig(hidden=(16,), **extra), "cpu")
    loss = learner.sac_loss
    assert isinstance(learner.target_updater, LeafSoftUpdate)
    networks = learner.target_updater.networks
    reference = SoftUpdate(copy.deepcopy(loss), tau=0.1)
    leaf = LeafSoftUpdate(loss, networks, tau=0.1)
    initial = {name: getattr(loss, f"target_{name}_params").flatten_keys().clone() for name in networks}
    for step in range(3):
        for module in (loss, reference.loss_module):
            with torch.no_grad():
                for name in networks:
                    for i, p in enumerate(getattr(module, f"{name}_params").values(True, True)):
                        p.add_(0.1 * (step + 1) * (i + 1))  # the same "training step" on both copies
        leaf.step()
        reference.step()
    moved = 0
    for name in networks:
        ours = getattr(loss, f"target_{name}_params").flatten_keys()
        theirs = getattr(reference.loss_module, f"target_{name}_params").flatten_keys()
        for key in ours.keys():
            torch.testing.assert_close(ours[key], theirs[key], msg=f"{name}.{key}")
            moved += not torch.equal(ours[key], initial[name][key])
    assert moved == sum(len(initial[name].keys()) for name in networks)  # every target tensor moved
    with pytest.raises(ValueError, match="no parameters and targets named"):
        LeafSoftUpdate(loss, ["critic"], tau=0.1)


def test_vae_loss_formula():
    torch.manual_seed(0)
    vae = VAEDensity(2 + K, code_size=8, hidden=(16,))
    batch = _transitions(32)
    torch.manual_seed(3)
    out = VAELoss(vae, beta=0.5)(batch)
    x = torch.cat([batch["next", "observation"], batch["skill"]], -1)
    mu, logvar = vae.encode(x)
    torch.manual_seed(3)
    reconstruction, _, _ = vae(x)
    kl = (0.5 * (mu**2 + logvar.exp() - 1 - logvar)).sum(-1).mean()
    recon = (x - reconstruction).pow(2).mean()
    torch.testing.assert_close(out["loss_vae"], 0.5 * kl + recon)
    torch.testing.assert_close(out["kl"], kl)
    assert vae.novelty(x).shape == (32,)


class _FixedLogits(torch.nn.Module):
    def __init__(self, logits):
        super().__init__()
        self.logits = torch.nn.Parameter(torch.as_tensor(logits, dtype=torch.float32))

    def forward(self, state):
        return self.logits.expand(*state.shape[:-1], -1)


class _FixedNovelty(VAEDensity):
    def novelty(self, x):
        return x[..., 0]  # the state's x coordinate


def test_smm_reward_formula():
    batch = _transitions(16)
    logits = torch.tensor([0.0, 1.0, 2.0, 3.0])
    reward = SMMReward(_FixedLogits(logits), _FixedNovelty(2 + K, 4, (4,)), K, nu_discriminator=2.0, nu_density=0.5)
    expected = 2.0 * (torch.log_softmax(logits, -1)[batch["skill_id"]] + math.log(K)) \
        + 0.5 * batch["next", "observation"][:, 0]
    torch.testing.assert_close(reward(batch), expected.unsqueeze(-1))


@pytest.mark.parametrize("reward_mode", ["recompute", "frozen"])
def test_sac_batches_get_the_current_models_rewards_unless_frozen(reward_mode):
    """"recompute": the SAC loss sees the SMM reward of the models as they are at that update, and the caller's
    batch (and the replay storage) keep the collected rewards; "frozen": the stored rewards."""
    torch.manual_seed(0)
    learner = SMMLearner(SMMConfig(hidden=(32, 32), nu_density=0.0, reward_mode=reward_mode, speed=SMMSpeed(joint_update=False)), "cpu")
    replay = make_smm_replay_buffer(256)
    stored = _transitions(256)
    replay.extend(stored.clone())
    batch = replay.sample(256)
    collected = batch["next", "reward"].clone()
    torch.testing.assert_close(collected, stored["next", "reward"][batch["index"]])  # the buffer computes nothing
    rewards = []
    for _ in range(2):
        _, stats = learner.joint_loss(batch, batch)
        with torch.no_grad():
            current = learner.reward(batch).mean()
        rewards.append(stats["reward"])
        if reward_mode == "recompute":
            torch.testing.assert_close(stats["reward"], current)
        else:
            torch.testing.assert_close(stats["reward"], collected.mean())
        for _ in range(20):  # the discriminator moves, so do the recomputed rewards
            learner.aux_update(replay.sample(128))
    assert (abs(float(rewards[1] - rewards[0])) > 1e-3) == (reward_mode == "recompute")
    torch.testing.assert_close(batch["next", "reward"], collected)  # the caller's batch is left as it was
    torch.testing.assert_close(replay.storage[:256]["next", "reward"], stored["next", "reward"])


def test_joint_update_draws_both_minibatches_at_once():
    """update_from: one replay draw of 2 x batch_size rows, split into the aux and the SAC minibatch."""
    learner = SMMLearner(SMMConfig(hidden=(32, 32), batch_size=16), "cpu")
    replay = make_smm_replay_buffer(256)
    replay.extend(_transitions(256))
    seen = []
    learner.joint_update = lambda aux, sac: seen.append((aux.batch_size, sac.batch_size))
    original_sample = replay.sample
    replay.sample = lambda n: seen.append(n) or original_sample(n)
    learner.update_from(replay)
    assert seen == [32, (torch.Size([16]), torch.Size([16]))]


def test_value_network_option_trains_a_v_network_sac_v1():
    """value_network=True: SACLoss with a V(s, z) net (SAC v1, the reference); its loss is in the update."""

    with pytest.raises(ValueError, match="needs sac_loss='torchrl'"):
        SMMConfig(value_network=True)
    torch.manual_seed(0)
    learner = SMMLearner(SMMConfig(hidden=(32, 32), value_network=True, sac_loss="torchrl", speed=SMMSpeed(joint_update=False)), "cpu")
    sac_replay = make_smm_replay_buffer(256)
    sac_replay.extend(_transitions(256))
    value_params = dict(learner.sac_loss.value_network_params.flatten_keys().items())
    before = {k: v.detach().clone() for k, v in value_params.items()}
    out = learner.sac_loss(sac_replay.sample(128))
    assert "loss_value" in out.keys() and out["loss_value"] > 0
    learner.sac_update(sac_replay.sample(128))
    assert any(not torch.equal(before[k], v) for k, v in value_params.items())  # V moved with the update
    target = dict(learner.sac_loss.target_value_network_params.flatten_keys().items())
    assert set(target) == set(value_params)


@pytest.mark.parametrize("value_network", [False, True])
def test_joint_update_equals_the_aux_and_sac_steps_in_turn(value_network):
    """With frozen rewards, one backward + one Adam step over both losses is the two steps in a row."""
    extra = dict(value_network=True, sac_loss="torchrl") if value_network else {}
    config = SMMConfig(hidden=(32, 32), reward_mode="frozen", **extra)
    torch.manual_seed(0)
    joint = SMMLearner(config, "cpu")
    torch.manual_seed(0)
    sequential = SMMLearner(config.with_speed(joint_update=False), "cpu")
    aux_batch, sac_batch = _transitions(64, seed=1), _transitions(64, seed=2)
    for _ in range(3):
        torch.manual_seed(5)
        joint.joint_update(aux_batch.clone(), sac_batch.clone())
        torch.manual_seed(5)
        sequential.aux_update(aux_batch.clone())
        sequential.sac_update(sac_batch.clone())
    for (name, a), b in zip(joint.state_dict().items(), sequential.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("separate", [True, False])
def test_compiled_joint_update_equals_eager(separate, cpu_compile):
    """compile_update: the same parameters after several updates as eager (same noise), from one graph; a
    second learner of other settings (the tree maze's alpha and reward weights) gets its own graph."""
    for maze in ("square", "tree"):
        config = SMMConfig.for_maze(maze, hidden=(32, 32), separate_policies=separate)
        torch.manual_seed(0)
        eager = SMMLearner(config, "cpu")
        torch.manual_seed(0)
        compiled = SMMLearner(config.with_speed(compile_update=True), "cpu")
        for step in range(3):  # batches with different per-skill counts: the routing's width changes
            aux_batch, sac_batch = _transitions(64, seed=2 * step + 1), _transitions(64, seed=2 * step + 2)
            for learner in (eager, compiled):
                torch.manual_seed(5 + step)
                learner.joint_update(aux_batch.clone(), sac_batch.clone())
        for (name, a), b in zip(compiled.state_dict().items(), eager.state_dict().values()):
            torch.testing.assert_close(a, b, msg=f"{maze}: {name}", rtol=1e-4, atol=1e-5)
        compiled_stats, eager_stats = compiled.pop_stats(), eager.pop_stats()
        for name in ("loss_qvalue", "reward", "loss_vae"):
            assert compiled_stats[name] == pytest.approx(eager_stats[name], rel=1e-4), (maze, name)


def test_compiled_joint_loss_is_one_graph(cpu_compile):
    """Fails loudly if torch stops capturing the routing's data-dependent width (dynamo's
    ``capture_scalar_outputs``, a private option) and the loss splits into several graphs."""
    from edl_torchrl.stages.smm import compile_joint_loss

    assert hasattr(torch._dynamo.config, "capture_scalar_outputs")
    learner = SMMLearner(SMMConfig(hidden=(32, 32)), "cpu")
    with torch._dynamo.config.patch(capture_scalar_outputs=True):
        explanation = torch._dynamo.explain(learner.joint_loss)(_transitions(64, seed=1), _transitions(64, seed=2))
    assert (explanation.graph_count, explanation.graph_break_count) == (1, 0), explanation.break_reasons
    compiled = compile_joint_loss(learner.joint_loss)
    torch.manual_seed(0)
    loss, stats = compiled(_transitions(64, seed=1), _transitions(64, seed=2))
    torch.manual_seed(0)
    eager_loss, eager_stats = learner.joint_loss(_transitions(64, seed=1), _transitions(64, seed=2))
    torch.testing.assert_close(loss, eager_loss, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(stats, eager_stats, rtol=1e-5, atol=1e-5)


# ------------------------------------------------------------------------------------------ config / artifact
def test_speed_switches_live_apart_and_old_flat_configs_still_load():
    """The algorithm's settings and the speed switches are separate; a config saved with the switches at the
    top (before SMMConfig.speed) reads back the same."""
    config = SMMConfig(alpha=0.1).with_speed(compile_update=True, policy_routing="dense")
    assert {f.name for f in dataclasses.fields(SMMSpeed)}.isdisjoint(f.name for f in dataclasses.fields(SMMConfig))
    assert SMMConfig.from_dict(dataclasses.asdict(config)) == config
    assert SMMConfig(**dataclasses.asdict(config)) == config  # the nested dict is read back as an SMMSpeed
    flat = {k: v for k, v in dataclasses.asdict(config).items() if k != "speed"}
    flat.update(compile_update=True, policy_routing="dense", joint_update=True, flush_denormals=True)
    assert SMMConfig.from_dict(flat) == config


def test_config_validation_and_maze_defaults():
    with pytest.raises(ValueError, match="compile_update"):
        SMMConfig(speed=SMMSpeed(compile_update=True, joint_update=False))
    with pytest.raises(ValueError, match="compile_update"):
        SMMConfig(sac_loss="torchrl", speed=SMMSpeed(compile_update=True))
    with pytest.raises(ValueError, match="reward_mode"):
        SMMConfig(reward_mode="sometimes")
    with pytest.raises(ValueError, match="sac_loss"):
        SMMConfig(sac_loss="mine")
    with pytest.raises(ValueError, match="multiple of num_envs"):
        SMMConfig(steps_per_epoch=1000, num_envs=3)
    tree = SMMConfig.for_maze("tree")
    assert (tree.alpha, tree.nu_density, tree.states_epoch) == (0.1, 1.0, 5)
    square = SMMConfig.for_maze("square_a")
    assert (square.alpha, square.nu_density, square.states_epoch) == (1.0, 0.05, None)


# ------------------------------------------------------------------------------------------ end to end
@pytest.mark.parametrize("reward_mode, compile_update", [("recompute", False), ("frozen", False), ("recompute", True)])
def test_same_seed_same_run(reward_mode, compile_update, request):
    if compile_update:
        request.getfixturevalue("cpu_compile")
    config = SMMConfig(epochs=2, steps_per_epoch=100, warmup_steps=50, num_envs=10, hidden=(32, 32),
                       save_states_every=2, reward_mode=reward_mode, speed=SMMSpeed(compile_update=compile_update))
    first, second = (explore_smm("square", config, seed=3, progress=False) for _ in range(2))
    torch.testing.assert_close(first.states()["observation"], second.states()["observation"])
    assert first.metrics[-1]["loss_qvalue"] == second.metrics[-1]["loss_qvalue"]
    assert first.metrics[-1]["updates"] == 100


@pytest.mark.parametrize("flush", [True, False])
def test_updates_run_with_denormals_flushed_unless_disabled(monkeypatch, flush):
    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU cannot flush denormals")
    seen, update = [], SMMLearner.update_from

    def recording_update(self, replay):
        seen.append(bool(torch.tensor([1e-40]) * 1.0 == 0))
        update(self, replay)
    monkeypatch.setattr(SMMLearner, "update_from", recording_update)
    config = SMMConfig(epochs=1, steps_per_epoch=100, warmup_steps=50, hidden=(16,), speed=SMMSpeed(flush_denormals=flush))
    explore_smm("square", config, seed=0, progress=False)
    assert seen and all(f == flush for f in seen)
    assert not bool(torch.tensor([1e-40]) * 1.0 == 0)  # the caller's default afterwards


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny SMM run on the bottleneck maze (3 x 600 steps), interrupted after 2 epochs and resumed."""
    run_dir = tmp_path_factory.mktemp("smm_run")
    config = SMMConfig(epochs=2, steps_per_epoch=600, warmup_steps=300, num_envs=10, save_states_every=1)
    explore_smm("bottleneck", config, run_dir=run_dir, seed=0, progress=False)
    resumed = explore_smm("bottleneck", SMMConfig(**{**config.__dict__, "epochs": 3}), run_dir=run_dir, seed=0,
                          progress=False)
    return run_dir, resumed


def test_smm_explores_more_than_a_random_policy(tiny_run):
    from edl_torchrl.envs import get_maze
    from edl_torchrl.eval.metrics import cell_coverage, state_entropy

    _, artifact = tiny_run
    maze = get_maze("bottleneck")
    smm_states = artifact.states()["observation"]
    random_states = explore_random("bottleneck", num_steps=smm_states.shape[0], seed=0)["observation"]
    assert smm_states.shape == random_states.shape == (1800, 2)
    smm_cov, random_cov = cell_coverage(smm_states, maze), cell_coverage(random_states, maze)
    # entropy of the per-cell histogram: at this tiny budget the finer 4x4-per-cell histogram is dominated by
    # where inside a cell states pile up (walls), the per-cell one by how evenly the maze is visited
    smm_h, random_h = state_entropy(smm_states, maze, 1), state_entropy(random_states, maze, 1)
    assert smm_cov > random_cov + 0.05, (smm_cov, random_cov)
    assert smm_h > random_h + 0.05, (smm_h, random_h)
    # the skills became distinguishable (chance: 1/K)
    assert artifact.metrics[-1]["discriminator_accuracy"] > 0.4


def test_run_resumes_and_writes_its_artifacts(tiny_run):
    run_dir, artifact = tiny_run
    assert [m["epoch"] for m in artifact.metrics] == [1, 2, 3]
    assert artifact.metrics[-1]["updates"] == 600 and artifact.metrics[0]["updates"] == 310
    assert sorted(artifact.snapshots) == [1, 2, 3]
    assert artifact.states(1).batch_size == torch.Size([600])
    assert artifact.states(3).batch_size == torch.Size([1800])
    # the buffer grows: each snapshot starts with the previous one
    torch.testing.assert_close(artifact.states(3)["observation"][:600], artifact.states(1)["observation"])
    loaded = SMMArtifact.load(run_dir)
    assert loaded.config.epochs == 3 and len(loaded.metrics) == 3
    torch.testing.assert_close(loaded.states()["observation"], artifact.states()["observation"])
    assert loaded.states_path(2).exists()
    with pytest.raises(ValueError, match="saved epochs"):
        loaded.states(4)
    td = artifact.states().exclude("skill_id")
    actions = loaded.actor(td.set("skill", F.one_hot(artifact.states()["skill_id"], K).float()))["action"]
    assert actions.abs().max() <= 0.95
    per_epoch = __import__("json").loads((run_dir / "metrics.json").read_text())["per_epoch"]
    assert len(per_epoch["cell_coverage"]) == 3 and per_epoch["discriminator_accuracy"][-1] > 1 / K
