"""Task success of a policy on a sparse-reward task env: what the downstream curves plot.

:class:`TaskEvaluator` is a Learn-stage evaluator (``evaluator(actor, epoch) -> metrics``): it builds a
fresh task env of E rows with a seed derived from the epoch, rolls the policy out for one episode's
worth of frames (stochastic actions, as the policy is trained) and reports the share of episodes that
reached the goal, with the maze steps the learner had used by then (so meta-controllers, whose frames
are skill calls, and flat policies, whose frames are maze steps, share one x axis).

:meth:`TaskEvaluator.best_sequence` is the meta-controller's reference: the success of the best fixed
(open-loop) sequence of skills, found by trying every sequence; it tells a task the skills cannot solve
from a controller that has not learned to solve it.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["TaskEvaluator", "all_action_sequences", "episode_paths", "first_episode_success"]


def first_episode_success(data: TensorDictBase) -> torch.Tensor:
    """``[E]`` bool: whether each row's first episode of a rollout ``[E, T]`` earned a reward (reached the goal).

    Rows are auto-reset inside a rollout; steps after a row's first ``done`` belong to later episodes and
    do not count."""
    reward = data.get(("next", "reward")).squeeze(-1)
    done = data.get(("next", "done")).squeeze(-1).to(torch.long)
    earlier_dones = done.cumsum(-1) - done
    return ((reward > 0) & (earlier_dones == 0)).any(-1)


def episode_paths(data: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """The first episode of each row of a rollout ``[E, T]``: ``(positions [E, L, 2], reached [E])``.

    Positions are the start and every maze position after it (``L = T * H + 1`` when the steps report their
    ``"path"`` of H positions, else ``T + 1``); positions after the first episode's end are NaN."""
    done = data.get(("next", "done")).squeeze(-1).to(torch.long)
    in_first = (done.cumsum(-1) - done) == 0  # [E, T]
    path = data.get(("next", "path"), None)
    if path is None:
        path = data.get(("next", "observation")).unsqueeze(-2)  # [E, T, 1, 2]
    steps = path.masked_fill(~in_first[..., None, None], float("nan")).flatten(1, 2)
    start = data.get("observation")[:, :1]
    return torch.cat([start, steps], dim=1), first_episode_success(data)


def all_action_sequences(num_actions: int, length: int) -> torch.Tensor:
    """``[num_actions ** length, length]`` long: every sequence of ``length`` actions, in lexicographic order."""
    grids = torch.meshgrid(*[torch.arange(num_actions)] * length, indexing="ij")
    return torch.stack(grids, -1).reshape(-1, length)


class TaskEvaluator:
    """``task_success`` of ``episodes`` episodes of a policy, and ``maze_steps`` used so far.

    Args:
        make_env: ``(num_envs, seed) -> EnvBase`` a task env (episodes end on success with reward 1).
        episode_frames: frames of one episode at most (skill calls, or maze steps for a flat policy).
        maze_steps_per_epoch: maze steps the learner collects per epoch (for ``maze_steps``).
        episodes: E, the episodes per evaluation.
        seed: base seed (epoch ``e`` uses ``seed + 1000 * e``: a resumed run evaluates as an uninterrupted one).
    """

    def __init__(self, make_env: Callable[[int, int], EnvBase], *, episode_frames: int, maze_steps_per_epoch: int,
                 episodes: int = 100, seed: int = 0) -> None:
        self.make_env, self.episode_frames, self.episodes, self.seed = make_env, episode_frames, episodes, seed
        self.maze_steps_per_epoch = maze_steps_per_epoch
        self.last_rollout: TensorDictBase | None = None

    def rollout(self, policy: Callable | None, seed: int, num_envs: int | None = None,
                actions: Sequence[torch.Tensor] | None = None) -> TensorDictBase:
        """One evaluation rollout ``[E, episode_frames]`` (``policy=None``: uniformly random actions; ``num_envs``
        rows instead of E when given; ``actions``: one precomputed action per frame instead of a policy)."""
        env = self.make_env(num_envs or self.episodes, seed)
        cuda = [env.device] if env.device is not None and env.device.type == "cuda" else []
        if actions is not None:
            actions = [action.to(env.device) for action in actions]
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM), torch.random.fork_rng(devices=cuda):
            torch.manual_seed(seed)  # the evaluation's own stream: it never shifts the learner's sampling
            return env.rollout(self.episode_frames, policy, actions=actions, break_when_any_done=False)

    def __call__(self, actor: nn.Module, epoch: int) -> dict[str, Any]:
        self.last_rollout = self.rollout(actor, self.seed + 1000 * epoch)
        return {"task_success": float(first_episode_success(self.last_rollout).float().mean()),
                "maze_steps": (epoch + 1) * self.maze_steps_per_epoch}

    def random_success(self) -> float:
        """The success rate of uniformly random actions (for a meta-controller: a random skill per call)."""
        return float(first_episode_success(self.rollout(None, self.seed + 999)).float().mean())

    def sequence_success(self, sequences: torch.Tensor, episodes: int, seed: int) -> torch.Tensor:
        """``[S]``: the success rate of each fixed action sequence ``sequences [S, episode_frames]`` over
        ``episodes`` episodes each (all S * episodes episodes in one batched, open-loop rollout)."""
        rows = sequences.repeat_interleave(episodes, dim=0)
        data = self.rollout(None, seed, num_envs=rows.shape[0], actions=rows.T.unbind(0))
        return first_episode_success(data).reshape(-1, episodes).float().mean(-1)

    def best_sequence(self, num_actions: int, *, screen_episodes: int = 20,
                      max_sequences: int = 1000) -> dict[str, Any]:
        """The best fixed sequence of ``episode_frames`` discrete actions (for a meta-controller: skill calls).

        Every sequence is screened on ``screen_episodes`` episodes and the screen's best is evaluated on E
        fresh episodes: ``best_sequence_success`` is an unbiased estimate for that sequence, so a lower bound
        on the best sequence's (a sequence that rarely succeeds can be missed by the screen), while
        ``best_sequence_screen``, the screen's maximum, is biased upwards. When no screened episode succeeds,
        ``best_sequence`` is None and the success 0; with more than ``max_sequences`` sequences nothing is
        tried (all values None)."""
        if num_actions ** self.episode_frames > max_sequences:
            return {"best_sequence": None, "best_sequence_success": None, "best_sequence_screen": None}
        sequences = all_action_sequences(num_actions, self.episode_frames)
        screen = self.sequence_success(sequences, screen_episodes, self.seed + 998)
        if not bool(screen.max() > 0):
            return {"best_sequence": None, "best_sequence_success": 0.0, "best_sequence_screen": 0.0}
        best = sequences[int(screen.argmax())]
        held_out = self.sequence_success(best.unsqueeze(0), self.episodes, self.seed + 997)
        return {"best_sequence": best.tolist(), "best_sequence_success": float(held_out[0]),
                "best_sequence_screen": float(screen.max())}
