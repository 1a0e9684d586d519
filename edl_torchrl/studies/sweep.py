"""Multi-seed sweeps of any recipe on Ray Tune.

A sweep is a recipe, a grid of flag values and a list of seeds; every (setting, seed) is one trial,
a Ray Tune trial that runs the recipe script as a user would (``python recipes/<recipe>.py ...
--seed S --out <sweep>/<setting>/seed_<S>``) in its own single-threaded process. Ray schedules one
trial per ``--cpus-per-trial`` CPUs of the local machine (``ray.init()``) or of an existing cluster
(``--address``: the checkout goes to every node with Ray's ``runtime_env``, see :mod:`.cluster`).

Each trial writes the recipe's usual run directory; a trial that finished leaves
``trial_done.json`` there. Re-running the same sweep skips finished trials and restarts the others
with the same ``--out``, where the recipes resume from their own checkpoints. ``sweep.json`` records
what the directory holds; a different recipe, grid or set of trailing flags is refused.

Without ``storage`` the trials write straight into ``--out`` (one machine, or a cluster that shares that
disk). With ``storage`` (a path every node sees, or an ``s3://`` / ``gs://`` URI) each trial runs in its Ray
trial directory on its node and is mirrored to ``<storage>/<out's name>/`` as it runs (:mod:`.storage`);
the driver pulls every trial back into ``--out``, and a rerun resumes each unfinished trial from its last
synced checkpoint, on whichever node Ray gives it.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from edl_torchrl.cli import RECIPES, RecipeArgumentError, flags_for_field, has_flag, recipe_parser
from edl_torchrl.studies.cluster import PROJECT_ROOT, ClusterInputError, code_runtime_env, shipped_argv
from edl_torchrl.studies.storage import Mirror, SweepStorage
from edl_torchrl.utils.checkpoint import CHECKPOINT_FILE
from edl_torchrl.utils.run import RefusedError, RunDir

__all__ = ["SEED_PLACEHOLDER", "ClusterOptions", "SweepError", "SweepInterrupted", "SweepSpec", "Trial", "default_sweep_dir", "parse_grid", "plan_trials", "trial_seconds",
           "run_sweep", "run_sweeps"]

SPEC_FILE = "sweep.json"
DONE_FILE = "trial_done.json"
LOG_FILE = "trial.log"
#: A trial's time so far, one entry per run of its recipe (a stopped trial resumes with another): rewritten
#: every ``TIME_HEARTBEAT`` seconds while the recipe runs, so a killed run's time is kept to within that.
TIME_FILE = "trial_time.json"
TIME_HEARTBEAT = 30.0
#: In a flag value, replaced by each trial's seed (per-seed inputs, e.g. ``--smm-buffer runs/smm/seed_{seed}``).
SEED_PLACEHOLDER = "{seed}"
#: Flags the sweep sets itself on every trial.
RESERVED_FLAGS = ("--seed", "--out", "--no-progress")
#: Final metrics shown beside a finished trial (its progress line, ``status``), when its recipe has them.
SHOWN_METRICS = ("cell_coverage", "skills_outside_by_mean", "skills_reaching_goal", "mean_return")
RECIPES_DIR = PROJECT_ROOT / "recipes"


class SweepError(RefusedError):
    """A sweep that cannot start (bad recipe, grid, flags, directory or cluster); nothing was run."""


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped (Ctrl-C) before all its trials finished; the message says how many and how to resume."""


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: ``recipe`` over the cartesian product of ``grid`` (flag -> values) x ``seeds``,
    each trial with the trailing ``extra`` flags too. Flags are spelled as on the command line."""

    recipe: str
    seeds: tuple[int, ...]
    grid: tuple[tuple[str, tuple[str, ...]], ...] = ()
    extra: tuple[str, ...] = ()

    def settings(self) -> list[tuple[tuple[str, str], ...]]:
        """Every combination of grid values, as ((flag, value), ...) in grid order."""
        if not self.grid:
            return [()]
        flags = [flag for flag, _ in self.grid]
        return [tuple(zip(flags, values)) for values in itertools.product(*(v for _, v in self.grid))]

    def identity(self) -> dict[str, Any]:
        """What must match for a directory to hold this sweep (seeds may be added later)."""
        return {"recipe": self.recipe, "grid": [[f, list(v)] for f, v in self.grid], "extra": list(self.extra)}

    def to_json(self) -> dict[str, Any]:
        return {**self.identity(), "seeds": list(self.seeds)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "SweepSpec":
        return cls(recipe=data["recipe"], seeds=tuple(int(s) for s in data["seeds"]),
                   grid=tuple((f, tuple(v)) for f, v in data["grid"]), extra=tuple(data["extra"]))


@dataclasses.dataclass(frozen=True)
class Trial:
    """One (setting, seed) of a sweep: its recipe flags and run directory."""

    setting: tuple[tuple[str, str], ...]
    seed: int
    argv: tuple[str, ...]
    run_dir: Path

    @property
    def label(self) -> str:
        values = " ".join(f"{flag.lstrip('-')}={_short(value)}" for flag, value in self.setting)
        return f"{values + ' ' if values else ''}seed={self.seed}"

    @property
    def finished(self) -> bool:
        return (self.run_dir / DONE_FILE).exists()


def trial_seconds(run_dir: str | os.PathLike) -> float | None:
    """A finished trial's wall time in seconds, as recorded in its ``trial_done.json``: the sum over its
    recipe's runs when it was stopped and resumed (None when the file is missing, unreadable or has no
    ``seconds``)."""
    seconds = read_json_quietly(Path(run_dir) / DONE_FILE).get("seconds")
    return float(seconds) if isinstance(seconds, (int, float)) else None


def read_json_quietly(path: Path) -> dict:
    """The JSON object in ``path``; ``{}`` when it is missing, unreadable or not an object (files that a
    running or stopped trial may have left half-written, read for reports only)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def parse_grid(items: Sequence[str]) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``["adam=original,torch", "--hidden-layers=2,3"]`` -> ((``--adam``, (...)), ...)."""
    grid, seen = [], set()
    for item in items:
        flag, sep, values = item.partition("=")
        flag = flag.strip()
        if not sep or not flag.lstrip("-"):
            raise SweepError(f"a grid entry is FLAG=V1,V2,...; got {item!r}")
        flag = "--" + flag.lstrip("-")
        split = tuple(v.strip() for v in values.split(","))
        if not values.strip() or any(not v for v in split):
            raise SweepError(f"grid flag {flag} has an empty value list or an empty value: {item!r}")
        if flag in seen:
            raise SweepError(f"grid flag {flag} is given twice")
        if len(set(split)) != len(split):
            raise SweepError(f"grid flag {flag} repeats a value: {item!r}")
        seen.add(flag)
        grid.append((flag, split))
    return tuple(grid)


def _short(value: str) -> str:
    """A path value by its file name (``docs/anchors/x.json`` -> ``x``), anything else as given."""
    return Path(value).stem if "/" in value or value.endswith(".json") else value


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "_"


def _setting_dir(setting: tuple[tuple[str, str], ...]) -> str:
    if not setting:
        return "default"
    return "__".join(f"{_slug(flag.lstrip('-'))}-{_slug(_short(value))}" for flag, value in setting)


def _grid_flag(parser, recipe: str, flag: str) -> str:
    """A grid key as the recipe's flag: itself when the recipe has it, else the one flag that sets a config
    field of that name (``lr`` -> ``--learn-lr``); two such flags are refused as ambiguous."""
    if has_flag(parser, flag):
        return flag
    candidates = flags_for_field(parser, flag)
    if len(candidates) > 1:
        raise SweepError(f"grid key {flag.lstrip('-')} names the fields of {', '.join(candidates)} in recipe "
                         f"{recipe}: use one of those flags")
    return candidates[0] if candidates else flag


def _flag_kind(parser, flag: str) -> str | None:
    """"switch" (an on/off flag), "value" (takes a value) or None (the recipe has no such flag), found
    by parsing the flag alone."""
    try:
        parser.check([flag])
    except RecipeArgumentError as err:
        if "unrecognized arguments" in str(err):
            return None
        if "expected one argument" in str(err):
            return "value"
    return "switch"


def _flag_argv(kind: str, flag: str, value: str) -> list[str]:
    """``[flag, value]``, or for an on/off flag ``[flag]`` / ``[]``."""
    if kind == "switch":
        if value.lower() in ("on", "true", "yes", "1"):
            return [flag]
        if value.lower() in ("off", "false", "no", "0"):
            return []
        raise SweepError(f"{flag} is an on/off flag: use on/off values in the grid, got {value!r}")
    return [flag, value]


def plan_trials(spec: SweepSpec, out: str | os.PathLike) -> list[Trial]:
    """Every trial of ``spec`` under ``out``, with its flags checked by the recipe's own parser.

    Raises :class:`SweepError` (before anything runs) for an unknown recipe, bad seeds, a flag the
    sweep sets itself, or flags / values the recipe refuses.
    """
    if spec.recipe not in RECIPES:
        raise SweepError(f"unknown recipe {spec.recipe!r}; choose one of {', '.join(RECIPES)}")
    if not spec.seeds or len(set(spec.seeds)) != len(spec.seeds):
        raise SweepError(f"seeds must be a non-empty list without repeats, got {list(spec.seeds)}")
    used = [f for f, _ in spec.grid] + [a.split("=")[0] for a in spec.extra if a.startswith("--")]
    reserved = sorted(set(used) & set(RESERVED_FLAGS))
    if reserved:
        raise SweepError(f"{', '.join(reserved)}: set by the sweep for every trial (use --seeds, --out); remove")
    parser = recipe_parser(spec.recipe)
    spec = dataclasses.replace(spec, grid=tuple((_grid_flag(parser, spec.recipe, flag), values)
                                                 for flag, values in spec.grid))
    kinds = {flag: _flag_kind(parser, flag) for flag, _ in spec.grid}
    unknown = sorted(f for f, kind in kinds.items() if kind is None)
    if unknown:
        raise SweepError(f"recipe {spec.recipe} has no flag {', '.join(unknown)} (see python recipes/"
                         f"{RECIPES[spec.recipe][0]} --help)")
    trials, dirs = [], set()
    for setting in spec.settings():
        flags = [a for flag, value in setting for a in _flag_argv(kinds[flag], flag, value)]
        directory = _setting_dir(setting)
        if directory in dirs:  # two settings whose values shorten to the same name
            directory = f"{directory}__{hashlib.sha1(repr(setting).encode()).hexdigest()[:6]}"
        dirs.add(directory)
        for seed in spec.seeds:
            run_dir = Path(out) / directory / f"seed_{seed}"
            per_seed = [a.replace(SEED_PLACEHOLDER, str(seed)) for a in (*spec.extra, *flags)]
            argv = (*per_seed, "--seed", str(seed), "--out", str(run_dir), "--no-progress")
            try:
                parser.check(argv)
            except RecipeArgumentError as err:
                values = ", ".join(f"{f}={v}" for f, v in setting) or "the trailing flags"
                raise SweepError(f"recipe {spec.recipe} refuses the trial ({values}, seed {seed}): {err}") from None
            trials.append(Trial(setting=setting, seed=seed, argv=argv, run_dir=run_dir))
    return trials


def read_spec(directory: str | os.PathLike) -> SweepSpec:
    """The spec recorded in ``directory/sweep.json`` (a sweep or its archive); refused when there is none or it
    cannot be read."""
    directory = Path(directory)
    try:
        return SweepSpec.from_json(json.loads((directory / SPEC_FILE).read_text()))
    except FileNotFoundError:
        raise SweepError(f"{directory} is not a sweep directory (no {SPEC_FILE})") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise SweepError(f"{directory / SPEC_FILE} is not a sweep record ({err})") from None


def default_sweep_dir(spec: SweepSpec) -> Path:
    """``runs/sweeps/<recipe>-<hash of recipe, grid and trailing flags>``: the same command, the same directory."""
    digest = hashlib.sha1(json.dumps(spec.identity(), sort_keys=True).encode()).hexdigest()[:8]
    return Path("runs") / "sweeps" / f"{spec.recipe}-{digest}"


def check_directory(spec: SweepSpec, out: Path) -> SweepSpec:
    """The spec to record in ``out/sweep.json`` (seeds merged with those already there); refuses a
    directory that holds another sweep or other files. Writes nothing."""
    path = out / SPEC_FILE
    if path.exists():
        try:
            stored = SweepSpec.from_json(json.loads(path.read_text()))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise SweepError(f"{path} is not a sweep record ({err}); use another --out") from None
        if stored.identity() != spec.identity():
            diff = [k for k in ("recipe", "grid", "extra") if stored.identity()[k] != spec.identity()[k]]
            raise SweepError(f"{out} holds another sweep (its {', '.join(diff)} differ: {stored.identity()}); "
                             "use another --out")
        return dataclasses.replace(spec, seeds=tuple(dict.fromkeys((*stored.seeds, *spec.seeds))))
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SweepError(f"{out} exists and is not a sweep directory (no {SPEC_FILE}); use another --out")
    return spec


# ---------------------------------------------------------------------------------------------- running
def run_trial_process(script: str | os.PathLike, argv: Sequence[str], run_dir: str | os.PathLike,
                      cwd: str | os.PathLike | None = None, record: Mapping[str, Any] | None = None,
                      heartbeat: float = TIME_HEARTBEAT) -> float:
    """Run one trial's recipe in a fresh single-threaded process, logging to ``run_dir/trial.log``;
    write ``trial_done.json`` (with ``record``: where it ran) when it succeeds. Returns the trial's wall
    time: this run's plus that of the earlier, stopped runs it resumed (``trial_time.json``); raises on
    failure."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    segments = [*_recorded_segments(run_dir), 0.0]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    start = time.time()
    with open(run_dir / LOG_FILE, "ab") as log:
        where = "".join(f" [{k} {v}]" for k, v in (record or {}).items())
        log.write(f"\n$ {sys.executable} {script} {' '.join(argv)}{where}\n".encode())
        log.flush()
        process = subprocess.Popen([sys.executable, str(script), *argv], stdout=log, stderr=subprocess.STDOUT,
                                   env=env, cwd=cwd, preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        try:
            code = _wait_recording_time(process, run_dir, segments, start, heartbeat)
        except BaseException:
            process.kill()
            raise
    if code != 0:
        tail = (run_dir / LOG_FILE).read_text(errors="replace").strip().splitlines()[-8:]
        raise RuntimeError(f"recipe exited with code {code} after {segments[-1]:.0f} s; end of {run_dir / LOG_FILE}:\n"
                           + "\n".join(tail))
    resumed = {"segments": segments} if len(segments) > 1 else {}
    (run_dir / DONE_FILE).write_text(json.dumps({"seconds": sum(segments), **resumed, "argv": list(argv),
                                                 **(record or {}), "finished": time.strftime("%Y-%m-%d %H:%M:%S")}))
    return sum(segments)


def _wait_recording_time(process: subprocess.Popen, run_dir: Path, segments: list[float], start: float,
                         heartbeat: float) -> int:
    """Wait for ``process``, rewriting ``trial_time.json`` every ``heartbeat`` seconds and once at its end
    (the last of ``segments`` is this run's time so far). Returns its exit code."""
    while True:
        try:
            code = process.wait(timeout=heartbeat)
        except subprocess.TimeoutExpired:
            code = None
        segments[-1] = time.time() - start
        (run_dir / TIME_FILE).write_text(json.dumps({"segments": segments}))
        if code is not None:
            return code


def _recorded_segments(run_dir: Path) -> list[float]:
    """The times of the earlier runs of this trial's recipe (none for a fresh trial, or an unreadable file)."""
    segments = read_json_quietly(run_dir / TIME_FILE).get("segments")
    return [float(s) for s in segments if isinstance(s, (int, float))] if isinstance(segments, list) else []


def _die_with_parent() -> None:
    """Linux: the recipe process gets SIGTERM when the trial's worker dies (an interrupted sweep
    leaves no orphaned training behind)."""
    import ctypes
    import signal

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _ray_trial(config: dict) -> None:
    """The Ray Tune trainable: one trial, then its final scalar metrics reported to Tune. The recipe is
    this worker's copy (on a cluster, the shipped one); with storage it runs in the Ray trial directory,
    resumed from and mirrored to the storage."""
    import ray
    from ray import tune

    trial = config["trial"]
    script = RECIPES_DIR / trial["recipe_file"]
    cwd = trial["cwd"] or str(PROJECT_ROOT)
    record = {"node": ray.get_runtime_context().get_node_id(), "code": str(PROJECT_ROOT)}
    mirror, storage = contextlib.nullcontext(), None
    if trial["storage"] is None:
        run_dir = Path(trial["run_dir"])
    else:
        storage = SweepStorage(trial["storage"])
        run_dir = Path(tune.get_context().get_trial_dir()) / "run"
        if storage.pull(trial["key"], run_dir):
            record["resumed_from"] = storage.path(trial["key"])
        mirror = Mirror(storage, trial["key"], run_dir, urgent=(CHECKPOINT_FILE, RunDir.STAGES),
                        period=trial["sync_period"])
    with mirror:
        seconds = run_trial_process(script, [*trial["argv"], "--out", str(run_dir)], run_dir, cwd=cwd, record=record)
    scalars = final_scalars(run_dir)
    if storage is not None:
        shutil.rmtree(run_dir, ignore_errors=True)  # all of it is in storage: the node's disk is not its home
    tune.report({"trial_seconds": seconds, **scalars})


def _trial_dirname(trial) -> str:
    """Ray Tune's name for a trial's directory: the sweep's name for it (``default-seed_0``) and Tune's id."""
    return f"{_slug(trial.config['trial']['key'])}_{trial.trial_id}"


def final_scalars(run_dir: Path) -> dict[str, float]:
    """The numbers of a finished run's final evaluation (``metrics.json``'s ``evaluation``, else ``final``)."""
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    final = metrics.get("evaluation") or metrics.get("final") or {}
    return {k: float(v) for k, v in final.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


class _Progress:
    """One line per finished trial, with the overall ETA (a Ray Tune callback, built lazily, that also
    fetches each ended trial from storage)."""

    def __init__(self, total: int, done_before: int, concurrency: int, name: str = "sweep") -> None:
        self.total, self.done, self.concurrency, self.name = total, done_before, max(1, concurrency), name
        self.durations: list[float] = []
        self.started: dict[str, float] = {}
        self.failed: list[str] = []

    def start(self, trial) -> None:
        self.started[trial.trial_id] = time.time()

    def finish(self, trial, error: bool = False) -> None:
        seconds = time.time() - self.started.pop(trial.trial_id, time.time())
        self.done += 1
        label = trial.config["trial"]["label"]
        if error:
            self.failed.append(label)
        else:
            self.durations.append(seconds)
        remaining = self.total - self.done
        eta = ""
        if remaining and self.durations:
            mean = sum(self.durations) / len(self.durations)
            eta = f"; ETA {minutes(math.ceil(remaining / self.concurrency) * mean)}"
        result = trial.last_result or {}
        shown = ", ".join(f"{k} {result[k]:.3g}" for k in SHOWN_METRICS if k in result)
        status = "FAILED (see its trial.log)" if error else f"{minutes(seconds)}{', ' + shown if shown else ''}"
        print(f"{self.name}: {self.done}/{self.total} done | {label}: {status}{eta}", flush=True)

    def callback(self):
        from ray import tune

        progress = self

        class Callback(tune.Callback):
            def on_trial_start(self, iteration, trials, trial, **info):
                progress.start(trial)

            def on_trial_complete(self, iteration, trials, trial, **info):
                _pull_back(trial.config["trial"])  # the driver's copy is there as soon as a trial ends
                progress.finish(trial)

            def on_trial_error(self, iteration, trials, trial, **info):
                _pull_back(trial.config["trial"])
                progress.finish(trial, error=True)

        return Callback()


def minutes(seconds: float) -> str:
    """``seconds`` as a short duration: ``42 s``, ``29.2 min``."""
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast when ``host:port`` (or ``ray://host:port``) does not answer: ``ray.init`` would keep
    retrying for minutes. ``auto`` and other forms are left to Ray."""
    import socket

    match = re.fullmatch(r"(?:ray://)?([^:/]+):(\d+)", address.strip())
    if match is None:
        return
    try:
        socket.create_connection((match.group(1), int(match.group(2))), timeout=timeout).close()
    except OSError as err:
        raise SweepError(f"no Ray cluster at --address {address}: {err}") from None


def connect_ray(address: str | None, cpus_per_trial: float, gpus_per_trial: float,
                runtime_env: Mapping[str, Any] | None = None) -> float:
    """``ray.init`` (local, all cores; or ``address``, with ``runtime_env``); returns how many trials fit at once."""
    import ray

    if cpus_per_trial <= 0 or gpus_per_trial < 0:
        raise SweepError(f"--cpus-per-trial must be > 0 and --gpus-per-trial >= 0, got {cpus_per_trial}, {gpus_per_trial}")
    kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    if address:
        _check_reachable(address)
    try:
        if address:
            ray.init(address=address, runtime_env=dict(runtime_env) if runtime_env else None, **kwargs)
        else:
            ray.init(address="local", num_cpus=os.cpu_count(), **kwargs)  # new, even if `ray start` ran here
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = f"at --address {address}" if address else "locally"
        raise SweepError(f"could not start or join a Ray cluster {where}: {str(err).splitlines()[0]}") from None
    resources = ray.cluster_resources()
    cpus, gpus = resources.get("CPU", 0.0), resources.get("GPU", 0.0)
    if cpus < cpus_per_trial or gpus < gpus_per_trial:
        ray.shutdown()
        raise SweepError(f"the Ray cluster has {cpus:g} CPUs and {gpus:g} GPUs; a trial asks for {cpus_per_trial:g} "
                         f"CPUs and {gpus_per_trial:g} GPUs")
    fit = cpus // cpus_per_trial
    return min(fit, gpus // gpus_per_trial) if gpus_per_trial else fit


@dataclasses.dataclass(frozen=True)
class ClusterOptions:
    """Where a sweep runs: ``address`` of a Ray cluster (None: start one here), ``storage`` that every node
    reads (None: trials write straight into ``--out``), ``pip``: also install the pinned dependencies on each
    node, ``retries``: times Tune restarts a trial that failed (e.g. its node died; it resumes from storage),
    ``sync_period``: seconds between pushes of a trial's other files (checkpoints go at once)."""

    address: str | None = None
    storage: str | None = None
    pip: bool = False
    retries: int = 0
    sync_period: float = 30.0

    @classmethod
    def add_arguments(cls, parser) -> None:
        """The flags of every command that runs sweeps (``--address``, ``--storage``, ...)."""
        parser.add_argument("--address", default=None, help="join a running Ray cluster (default: start one here); "
                            "this checkout is shipped to its nodes")
        parser.add_argument("--storage", default=None,
                            help="where the trials live while they run, seen by every node: a path (NFS) or a pyarrow "
                                 "URI (s3://, gs://); default: none, trials write straight into the output directory")
        parser.add_argument("--pip-deps", action="store_true",
                            help="with --address: each node also installs the pinned dependencies (leave off when the "
                                 "nodes' image has them)")
        parser.add_argument("--retries", type=int, default=0,
                            help="times Ray Tune restarts a failed trial (a lost node); it resumes from --storage")
        parser.add_argument("--sync-period", type=float, default=30.0,
                            help="seconds between pushes of a trial's logs to --storage (checkpoints go at once)")

    @classmethod
    def from_args(cls, args) -> "ClusterOptions":
        return cls(address=args.address, storage=args.storage, pip=args.pip_deps, retries=args.retries,
                   sync_period=args.sync_period)

    def check(self) -> None:
        if self.retries < 0 or self.sync_period <= 0:
            raise SweepError(f"--retries must be >= 0 and --sync-period > 0, got {self.retries}, {self.sync_period}")
        if self.pip and not self.address:
            raise SweepError("--pip-deps installs the dependencies on a cluster's nodes; it needs --address")


def run_sweep(spec: SweepSpec, out: str | os.PathLike | None = None, *, address: str | None = None,
              cpus_per_trial: float = 1.0, gpus_per_trial: float = 0.0, cluster: ClusterOptions | None = None) -> Path:
    """Run (or resume) the sweep ``spec`` in ``out`` (default :func:`default_sweep_dir`) on Ray Tune.

    Everything is checked before any trial starts (:class:`SweepError`): recipe, seeds, grid flags and
    values (by the recipe's parser), the directory, the storage, the Ray cluster. Prints one line per
    finished trial with the overall ETA; returns the sweep directory. Raises ``RuntimeError`` at the end if
    trials failed (the others finish first). ``cluster`` (or just ``address``) says where it runs.
    """
    out = Path(out) if out is not None else default_sweep_dir(spec)
    cluster = cluster or ClusterOptions(address=address)
    run_sweeps([(spec, out)], cpus_per_trial=cpus_per_trial, gpus_per_trial=gpus_per_trial, cluster=cluster)
    return out


def _trial_label(outs: Sequence[Path], out: Path, trial) -> str:
    """A trial's name in progress lines and failure reports: with several sweeps, its sweep directory
    relative to theirs in common (e.g. ``bottleneck_above_room/edl seed=0``), so trials of one recipe differ."""
    if len(outs) == 1:
        return trial.label
    root = Path(os.path.commonpath([str(o.resolve()) for o in outs]))
    return f"{out.resolve().relative_to(root).as_posix()} {trial.label}"


def _open_storage(cluster: ClusterOptions, spec: SweepSpec, out: Path) -> SweepStorage | None:
    """The sweep's directory in ``cluster.storage`` (``<storage>/<out's name>``), refused when it holds
    another sweep or cannot be read."""
    if cluster.storage is None:
        return None
    uri = cluster.storage.rstrip("/") + "/" + out.resolve().name
    try:
        storage = SweepStorage(uri)
        stored = storage.read_text(SPEC_FILE)
    except (OSError, ValueError) as err:
        raise SweepError(f"cannot read the storage {uri}: {str(err).splitlines()[0]}") from None
    record = json.loads(stored) if stored else None
    if record and SweepSpec.from_json(record).identity() != spec.identity():
        raise SweepError(f"the storage {uri} holds another sweep ({record}); use another --out or --storage")
    return storage


def _plan(spec: SweepSpec, out: Path, cluster: ClusterOptions):
    """Trials, record, storage of one sweep; storage's copies of its trials pulled into ``out`` first."""
    trials = plan_trials(spec, out)
    record = check_directory(spec, out)
    storage = _open_storage(cluster, spec, out)
    if storage is not None:
        for trial in trials:
            storage.pull(_trial_key(out, trial), trial.run_dir)
    return out, trials, record, storage


def _trial_key(out: Path, trial: Trial) -> str:
    return trial.run_dir.relative_to(out).as_posix()


def _trial_config(spec: SweepSpec, out: Path, trial: Trial, storage: SweepStorage | None, cluster: ClusterOptions,
                  label: str) -> dict[str, Any]:
    argv = list(trial.argv)
    at = argv.index("--out")
    flags = argv[:at] + argv[at + 2:]
    if cluster.address:
        try:
            flags = shipped_argv(flags)
        except ClusterInputError as err:
            raise SweepError(f"{label}: {err}") from None
    return {"recipe_file": RECIPES[spec.recipe][0], "argv": flags, "run_dir": str(trial.run_dir.resolve()),
            "key": _trial_key(out, trial), "label": label, "cwd": None if cluster.address else os.getcwd(),
            "storage": storage.uri if storage else None, "sync_period": cluster.sync_period}


def _pull_back(config: Mapping[str, Any]) -> None:
    """The driver's copy of a trial from storage (no-op for trials that write into ``--out``)."""
    if config["storage"] is not None:
        try:
            SweepStorage(config["storage"]).pull(config["key"], Path(config["run_dir"]))
        except OSError as err:
            print(f"sweep: could not fetch {config['label']} from {config['storage']}: {err}", file=sys.stderr)


def run_sweeps(sweeps, *, address: str | None = None, cpus_per_trial: float = 1.0, gpus_per_trial: float = 0.0,
               name: str = "sweep", cluster: ClusterOptions | None = None) -> None:
    """Run several ``(SweepSpec, out)`` sweeps as one Ray Tune run: their trials share the cluster (e.g. the
    runs of one paper figure, whatever their recipes). Checks, resume and progress as :func:`run_sweep`."""
    cluster = cluster or ClusterOptions(address=address)
    cluster.check()
    plans = [_plan(spec, Path(out), cluster) for spec, out in sweeps]
    total = sum(len(trials) for _, trials, _, _ in plans)
    pending = [(spec, out, t, storage) for (spec, _), (out, trials, _, storage) in zip(sweeps, plans)
               for t in trials if not t.finished]
    intro = (f"{name}: {', '.join(sorted({spec.recipe for spec, _ in sweeps}))}, {total} trial{'' if total == 1 else 's'} "
             f"({total - len(pending)} already finished)")
    if not pending:
        print(intro, flush=True)
        return
    outs = [out for out, *_ in plans]
    configs = [_trial_config(spec, out, t, storage, cluster, _trial_label(outs, out, t))
               for spec, out, t, storage in pending]
    runtime_env = None
    if cluster.address:
        try:
            runtime_env = code_runtime_env(pip=cluster.pip, exclude=_excluded_outs(out for out, *_ in plans))
        except ClusterInputError as err:
            raise SweepError(str(err)) from None
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # our one line per trial instead of Tune's tables
    import ray
    from ray import tune

    concurrency = connect_ray(cluster.address, cpus_per_trial, gpus_per_trial, runtime_env)
    print(f"{intro}; {int(concurrency)} at a time", flush=True)
    for out, _, record, storage in plans:
        out.mkdir(parents=True, exist_ok=True)
        (out / SPEC_FILE).write_text(json.dumps(record.to_json(), indent=1))
        if storage is not None:
            storage.write_text(SPEC_FILE, json.dumps(record.to_json(), indent=1))
    progress = _Progress(total, total - len(pending), int(min(concurrency, len(pending))), name)
    trainable = tune.with_resources(_ray_trial, {"cpu": cpus_per_trial, "gpu": gpus_per_trial})
    first_storage = plans[0][3]
    tuner = tune.Tuner(
        trainable,
        param_space={"trial": tune.grid_search(configs)},
        tune_config=tune.TuneConfig(reuse_actors=True, trial_dirname_creator=_trial_dirname),
        run_config=tune.RunConfig(name=time.strftime("run-%Y%m%d-%H%M%S"), verbose=0,
                                  storage_path=first_storage.tune_path if first_storage else str((plans[0][0] / "_ray").resolve()),
                                  failure_config=tune.FailureConfig(max_failures=cluster.retries),
                                  callbacks=[progress.callback()]),
    )
    try:
        tuner.fit()  # Ctrl-C: Tune stops the trials and returns (a second one raises KeyboardInterrupt)
    except KeyboardInterrupt:
        pass
    finally:
        ray.shutdown()
        for config in configs:
            _pull_back(config)
    if progress.failed:
        raise RuntimeError(f"{len(progress.failed)} trial(s) failed: {'; '.join(progress.failed)}; see their trial.log")
    unfinished = [config["label"] for config, (_, _, t, _) in zip(configs, pending) if not t.finished]
    if unfinished:
        shown = "; ".join(unfinished[:3]) + ("; ..." if len(unfinished) > 3 else "")
        raise SweepInterrupted(f"interrupted with {len(unfinished)} of {total} trials unfinished ({shown}); rerun the "
                               "same command to resume")


def _excluded_outs(outs) -> list[str]:
    """Sweep directories inside the checkout, left out of the code Ray ships."""
    excluded = []
    for out in outs:
        try:
            excluded.append(out.resolve().relative_to(PROJECT_ROOT).as_posix())
        except ValueError:
            continue
    return excluded
