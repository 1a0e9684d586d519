"""The paper's Figure 1: forward MI, reverse MI and EDL skills on the bottleneck maze, with coverage numbers.

    python recipes/figure1.py                       # trains what is missing (paper budget), then plots
    python recipes/figure1.py --epochs 10 --seed 1
    python recipes/figure1.py --forward-mi runs/fmi --reverse-mi runs/rmi --edl runs/edl   # reuse runs

Each panel comes from a run directory: a finished run there is reused (an unfinished one resumes), a missing
one is trained with its recipe (``recipes/forward_mi.py``, ``recipes/reverse_mi.py``,
``recipes/edl_bottleneck.py``). All three trained policies are then evaluated with one protocol: 20 stochastic
rollouts x 10 skills from the start cell's centre. Writes ``figure1.png`` (left: forward MI, middle: reverse MI,
right: EDL, the paper's order) and ``figure1.json`` (cell coverage, skills ending outside the start room,
I(S;Z) estimate per method) into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from matplotlib.figure import Figure
from torchrl.envs import TransformedEnv

sys.path.insert(0, str(Path(__file__).resolve().parent))

from edl_torchrl.envs import PointMazeEnv, get_maze  # noqa: E402
from edl_torchrl.eval import plot_skills, rollout_skills, save_figure  # noqa: E402
from edl_torchrl.modules import make_beta_actor  # noqa: E402
from edl_torchrl.transforms import SkillPrior  # noqa: E402
from edl_torchrl.utils import write_json_atomic  # noqa: E402

MAZE = "bottleneck"
START_ROOM = lambda s: (s[:, 0] < 4.5) & (s[:, 1] < 4.5)  # noqa: E731  (docs/reference.md §2.5)
PANELS = (("forward_mi", "Forward MI"), ("reverse_mi", "Reverse MI"), ("edl", "EDL"))


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--epochs", type=int, default=50, help="training budget of missing runs (paper: 50)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--forward-mi", default=None, help="run directory (default runs/forward_mi_bottleneck_s<seed>)")
    p.add_argument("--reverse-mi", default=None, help="run directory (default runs/reverse_mi_bottleneck_s<seed>)")
    p.add_argument("--edl", default=None, help="run directory (default runs/edl_bottleneck_s<seed>)")
    p.add_argument("--out", default=None, help="where the figure goes (default runs/figure1_s<seed>)")
    p.add_argument("--rollouts", type=int, default=20, help="rollouts per skill (Appendix D: 20)")
    budget = p.add_argument_group("budget of missing runs (defaults = the reference; lower for quick runs)")
    budget.add_argument("--updates-per-epoch", type=int, default=50)
    budget.add_argument("--batch-episodes", type=int, default=50, help="episodes (EDL+SR: pairs) per PPO batch")
    budget.add_argument("--vqvae-iterations", type=int, default=50_000)
    budget.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def run_dirs(args) -> dict[str, Path]:
    return {
        "forward_mi": Path(args.forward_mi or f"runs/forward_mi_{MAZE}_s{args.seed}"),
        "reverse_mi": Path(args.reverse_mi or f"runs/reverse_mi_{MAZE}_s{args.seed}"),
        "edl": Path(args.edl or f"runs/edl_{MAZE}_s{args.seed}"),
    }


def _finished(method: str, path: Path) -> bool:
    return (path / ("policy" if method == "edl" else "learn") / "learn.pt").exists()


def train_missing(method: str, path: Path, args) -> None:
    """Run (or resume) the method's recipe into ``path`` unless it already finished."""
    if _finished(method, path):
        return
    common = ["--epochs", str(args.epochs), "--seed", str(args.seed), "--device", args.device, "--out", str(path),
              "--updates-per-epoch", str(args.updates_per_epoch), "--eval-rollouts", str(args.rollouts)]
    common += ["--no-progress"] if args.no_progress else []
    if method == "edl":
        import edl_bottleneck

        edl_bottleneck.main(common + ["--num-pairs", str(args.batch_episodes),
                                      "--vqvae-iterations", str(args.vqvae_iterations)])
    else:
        import importlib

        importlib.import_module(method).main(["--maze", MAZE, "--num-envs", str(args.batch_episodes)] + common)


def load_policy(method: str, path: Path, device):
    """The trained actor and a template env whose SkillPrior gives it the right skill vectors."""
    if method == "edl":
        from edl_torchrl.stages.discovery import DiscoverArtifact

        artifact = DiscoverArtifact.load(path / "discover", device=device)
        recipe = json.loads((path / "config.json").read_text()).get("recipe", {})
        layers = recipe.get("hidden_layers") or (3 if recipe.get("reward", "sr") == "sr" else 2)
        actor = make_beta_actor(2, artifact.vqvae.code_size, (128,) * layers, device=device)
        only_used = recipe.get("skill_prior", "used") == "used"
        prior = artifact.skill_prior(seed=0, only_used=only_used, device=device)
        skill_ids = artifact.used_codes if only_used else list(range(artifact.num_codes))
        state = torch.load(path / "policy" / "learn.pt", map_location=device, weights_only=False)
    else:
        config = json.loads((path / "config.json").read_text())
        num_skills = int(config.get("skills", 10))
        actor = make_beta_actor(2, num_skills, normalize_inputs=bool(config.get("normalize_inputs", False)),
                                device=device)
        prior, skill_ids = SkillPrior(num_skills, seed=0, device=device), list(range(num_skills))
        state = torch.load(path / "learn" / "learn.pt", map_location=device, weights_only=False)
    actor.load_state_dict(state["actor"])
    env = TransformedEnv(PointMazeEnv(MAZE, num_envs=1, device=device), prior)
    return actor.eval(), env, skill_ids


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(1)
    maze = get_maze(MAZE, device=args.device)
    out = Path(args.out or f"runs/figure1_s{args.seed}")
    out.mkdir(parents=True, exist_ok=True)
    dirs = run_dirs(args)
    for method, _ in PANELS:
        train_missing(method, dirs[method], args)

    fig = Figure(figsize=(12, 4.3))
    axes = fig.subplots(1, 3)
    numbers = {}
    for ax, (method, title) in zip(axes, PANELS):
        actor, env, skill_ids = load_policy(method, dirs[method], args.device)
        rollouts = rollout_skills(actor, env, rollouts_per_skill=args.rollouts, skill_ids=skill_ids,
                                  start_state="center", seed=args.seed, keep_data=False)
        summary = rollouts.to_dict(maze, inside=START_ROOM, mutual_information=True)
        numbers[method] = {
            "run_dir": str(dirs[method]),
            "cell_coverage": summary["cell_coverage"],
            "skills_outside_start_room": summary["skills_outside"],
            "num_skills": summary["num_skills"],
            "mi": summary["mi"],
            "mi_log_k": summary["mi_log_k"],
        }
        plot_skills(maze, rollouts.positions, ax=ax,
                    title=f"{title}: coverage {summary['cell_coverage']:.2f}")
    save_figure(fig, out / "figure1.png")
    write_json_atomic(out / "figure1.json", {"maze": MAZE, "seed": args.seed, "rollouts_per_skill": args.rollouts,
                                             "start": "start cell centre", "methods": numbers})
    print(" | ".join(f"{m}: coverage {v['cell_coverage']:.2f}, {v['skills_outside_start_room']}/{v['num_skills']} "
                     f"skills outside the start room" for m, v in numbers.items()) + f" -> {out}", file=sys.stderr)
    return numbers


if __name__ == "__main__":
    main()
