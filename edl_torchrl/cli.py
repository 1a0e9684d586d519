"""Command-line flags of the recipes, in one place: the recipes parse with these parsers, and the sweep
tool checks every trial's flags with the same parsers before any trial starts.

``recipe_parser(name)`` returns the parser of recipe ``name`` (:data:`RECIPES`); ``check_args(name,
argv)`` parses and raises :class:`RecipeArgumentError` (a ``ValueError``) instead of exiting.
"""
from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

__all__ = ["RECIPES", "RecipeArgumentError", "RecipeArgumentParser", "check_args", "edl_parser", "mi_parser",
           "recipe_parser", "smm_parser"]

LOGGERS = ("csv", "tensorboard", "wandb", "mlflow", "none")


class RecipeArgumentError(ValueError):
    """Bad recipe flags (raised by :func:`check_args`; the recipes themselves print usage and exit)."""


class RecipeArgumentParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` with post-parse checks (``add_check``) and a non-exiting mode (``check``)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        kwargs.setdefault("allow_abbrev", False)  # a flag is spelled out: sweeps check flags by name
        super().__init__(*args, **kwargs)
        self._checks: list[Callable[[argparse.Namespace], str | None]] = []
        self._raise = False

    def add_check(self, check: Callable[[argparse.Namespace], str | None]) -> None:
        """``check(args)`` returns an error message, or None when the arguments are fine."""
        self._checks.append(check)

    def parse_args(self, args: Sequence[str] | None = None, namespace=None) -> argparse.Namespace:
        parsed = super().parse_args(args, namespace)
        for check in self._checks:
            message = check(parsed)
            if message:
                self.error(message)
        return parsed

    def check(self, argv: Sequence[str]) -> argparse.Namespace:
        """Parse ``argv``; raise :class:`RecipeArgumentError` on bad flags instead of exiting."""
        self._raise = True
        try:
            return self.parse_args(list(argv))
        finally:
            self._raise = False

    def error(self, message: str):
        if self._raise:
            raise RecipeArgumentError(message)
        super().error(message)


def _common(p: argparse.ArgumentParser, out_help: str) -> None:
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=None, help=out_help)
    p.add_argument("--no-progress", action="store_true")


def _positive(*names: str):
    def check(args):
        bad = [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is not None and getattr(args, n) < 1]
        return f"{', '.join(bad)} must be >= 1" if bad else None
    return check


def edl_parser(description: str | None = None, **defaults) -> RecipeArgumentParser:
    """Flags of ``recipes/edl.py``; ``defaults`` overrides (``edl_bottleneck.py`` pins maze / reward / explore)."""
    from edl_torchrl.envs import maze_names
    from edl_torchrl.objectives.sibling_rivalry import SR_EPSILON
    from edl_torchrl.optim import ADAM_FORMS
    from edl_torchrl.rewards.edl import REWARD_NAMES

    p = RecipeArgumentParser(description=description)
    p.add_argument("--maze", default="square", choices=maze_names())
    p.add_argument("--reward", default="sr", choices=REWARD_NAMES, help="EDL reward (sr = EDL + Sibling Rivalry)")
    p.add_argument("--explore", default="oracle", choices=("oracle", "smm"))
    p.add_argument("--smm-buffer", default=None, help="SMM run directory or states memmap (explore=smm)")
    p.add_argument("--smm-epoch", type=int, default=None, help="which saved SMM buffer (default: its config's)")
    p.add_argument("--centroids", default=None,
                   help="JSON {\"centroids\": [[x, y], ...], \"codebook\": [[...], ...]} (codebook optional): skip "
                        "Explore and Discover and use these skill goals (without a codebook each skill's input is "
                        "a fixed random code, --codebook-seed)")
    p.add_argument("--codebook-seed", type=int, default=0, help="seed of the random codes for --centroids")
    p.add_argument("--adam", default="original", choices=ADAM_FORMS,
                   help="Adam's eps before bias correction (original, as the original code) or after it (torch)")
    p.add_argument("--epochs", type=int, default=50, help="Learn epochs (paper budget: 50)")
    _common(p, "run directory (default runs/edl_<reward>_<maze>_s<seed>; edl_bottleneck.py: runs/edl_bottleneck_s<seed>)")
    budget = p.add_argument_group("budget overrides (defaults = the reference; lower them for quick runs / tests)")
    budget.add_argument("--num-samples", type=int, default=4096, help="oracle states for the VQ-VAE")
    budget.add_argument("--vqvae-iterations", type=int, default=50_000)
    budget.add_argument("--compile-vqvae", action="store_true", help="torch.compile the VQ-VAE step (~20%% faster)")
    budget.add_argument("--updates-per-epoch", type=int, default=50)
    budget.add_argument("--num-pairs", type=int, default=50, help="episodes (SR: sibling pairs) per PPO batch")
    budget.add_argument("--eval-rollouts", type=int, default=20, help="rollouts per skill in evaluations")
    budget.add_argument("--hidden-layers", type=int, default=None,
                        help="hidden layers of policy/value (default: 3 for sr as the reference runs it, else 2)")
    budget.add_argument("--sr-epsilon", type=float, default=SR_EPSILON)
    budget.add_argument("--skill-prior", default="used", choices=("used", "all"),
                        help="sample the codes in use (default; dead codes never train) or all K (the reference)")
    budget.add_argument("--anti-goal", default="rectified", choices=("rectified", "signed"),
                        help="sr's terminal term min(0, d(s,ag) - d(s,g)) (the reference) or unclipped (ablation)")
    budget.add_argument("--oracle-starts", type=float, default=0.0,
                        help="sr: share of training sibling pairs starting at an oracle state instead of the start "
                             "cell (0 = the reference; evaluation always starts in the start cell)")
    budget.add_argument("--advantage-norm", default="batch", choices=("batch", "skill"),
                        help="normalise advantages over the batch (the reference) or per skill (ablation)")
    p.set_defaults(**defaults)
    p.add_check(_positive("epochs", "num_samples", "vqvae_iterations", "updates_per_epoch", "num_pairs",
                          "eval_rollouts", "hidden_layers"))
    p.add_check(lambda a: None if 0.0 <= a.oracle_starts <= 1.0 else "--oracle-starts must lie in [0, 1]")
    p.add_check(lambda a: "--oracle-starts applies to sibling pairs: use it with --reward sr"
                if a.oracle_starts and a.reward != "sr" else None)
    p.add_check(lambda a: "--reward posterior needs a VQ-VAE; --centroids gives goals only"
                if a.centroids is not None and a.reward == "posterior" else None)
    return p


def mi_parser(method: str | None = None, description: str | None = None) -> RecipeArgumentParser:
    """Flags of the MI baselines (``recipes/mi_baseline.py``; ``method`` fixed by ``reverse_mi.py`` /
    ``forward_mi.py``)."""
    from edl_torchrl.envs import maze_names
    from edl_torchrl.optim import ADAM_FORMS

    p = RecipeArgumentParser(description=description)
    if method is None:
        p.add_argument("--method", choices=["reverse_mi", "forward_mi"], required=True)
    else:
        p.set_defaults(method=method)
    p.add_argument("--maze", default="bottleneck", choices=maze_names())
    p.add_argument("--epochs", type=int, default=50, help="training epochs (paper budget: 50)")
    _common(p, "run directory (default runs/<method>_<maze>_s<seed>)")
    p.add_argument("--skills", type=int, default=10)
    p.add_argument("--logger", default="csv", choices=LOGGERS)
    p.add_argument("--adam", default="original", choices=ADAM_FORMS,
                   help="Adam's eps before bias correction (original, as the original code) or after it (torch)")
    budget = p.add_argument_group("budget (defaults = the reference; smaller values for smoke tests)")
    budget.add_argument("--updates-per-epoch", type=int, default=50)
    budget.add_argument("--num-envs", type=int, default=50, help="episodes per PPO batch")
    budget.add_argument("--eval-rollouts", type=int, default=20, help="rollouts per skill in evaluations/plots")
    p.add_check(_positive("epochs", "updates_per_epoch", "num_envs", "eval_rollouts"))
    p.add_check(lambda a: None if a.skills >= 2 else "--skills must be >= 2")
    return p


def smm_parser(description: str | None = None) -> RecipeArgumentParser:
    """Flags of ``recipes/smm.py`` (None = the value of ``SMMConfig.for_maze``)."""
    from edl_torchrl.envs import maze_names
    from edl_torchrl.optim import ADAM_FORMS

    p = RecipeArgumentParser(description=description)
    p.add_argument("--maze", default="square", choices=maze_names())
    p.add_argument("--epochs", type=int, default=50, help="epochs of 1000 env steps (paper budget: 50)")
    _common(p, "run directory (default runs/smm_<maze>_s<seed>)")
    p.add_argument("--logger", default="csv", choices=LOGGERS)
    options = p.add_argument_group("options (defaults: SMMConfig.for_maze; the reference's choice per flag)")
    options.add_argument("--num-envs", type=int, default=None,
                         help="envs stepped together, one update per env step on average (10; reference 1)")
    options.add_argument("--steps-per-epoch", type=int, default=None, help="env steps per epoch (1000)")
    options.add_argument("--warmup-steps", type=int, default=None, help="transitions before updates (1000)")
    options.add_argument("--reward-mode", choices=["recompute", "frozen"], default=None,
                         help="recompute rewards at sample time (default) or freeze them at collection (reference)")
    options.add_argument("--shared-policy", action="store_true",
                         help="one policy net conditioned on the skill (reference code) instead of K stacked nets")
    options.add_argument("--paper-networks", action="store_true", help="2 hidden layers (Table 4) instead of 3")
    options.add_argument("--sac-loss", choices=["fused", "torchrl"], default=None)
    options.add_argument("--actor-q", choices=["min", "first"], default=None,
                         help="actor loss on min(Q1, Q2) (TorchRL's SAC v2, default) or Q1 only (the reference)")
    options.add_argument("--value-network", action="store_true",
                         help="SAC v1 with a V(s, z) network and its target, as the reference (needs --sac-loss torchrl)")
    options.add_argument("--adam", default=None, choices=ADAM_FORMS,
                         help="Adam's eps before bias correction (original, the default, as the original code) or "
                              "after it (torch)")
    p.add_check(_positive("epochs", "num_envs", "steps_per_epoch"))
    return p


#: recipe name -> (script under ``recipes/``, parser factory). The sweep tool runs these.
RECIPES: dict[str, tuple[str, Callable[[], RecipeArgumentParser]]] = {
    "edl": ("edl.py", lambda: edl_parser()),
    "edl_bottleneck": ("edl_bottleneck.py", lambda: edl_parser(maze="bottleneck", reward="sr", explore="oracle")),
    "reverse_mi": ("reverse_mi.py", lambda: mi_parser("reverse_mi")),
    "forward_mi": ("forward_mi.py", lambda: mi_parser("forward_mi")),
    "smm": ("smm.py", lambda: smm_parser()),
}


def recipe_parser(name: str) -> RecipeArgumentParser:
    if name not in RECIPES:
        raise RecipeArgumentError(f"unknown recipe {name!r}; choose one of {', '.join(RECIPES)}")
    return RECIPES[name][1]()


def check_args(name: str, argv: Sequence[str]) -> argparse.Namespace:
    """Parse ``argv`` with recipe ``name``'s parser, raising :class:`RecipeArgumentError` on bad flags."""
    return recipe_parser(name).check(argv)
