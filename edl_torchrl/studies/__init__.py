"""Studies: multi-seed sweeps of the recipes on Ray Tune, and their aggregation with confidence intervals."""
from .archive import ArchiveReport, archive_sweep
from .summary import (SettingResults, bootstrap_ci, bootstrap_difference, load_sweep, summarize_sweep,
                      summarize_sweeps)
from .status import SweepStatus, TrialStatus, render_status, sweep_status
from .sweep import (SEED_PLACEHOLDER, ClusterOptions, SweepError, SweepSpec, Trial, default_sweep_dir, parse_grid, plan_trials, run_sweep,
                    run_sweeps)

__all__ = [
    "SEED_PLACEHOLDER", "ArchiveReport", "ClusterOptions", "SettingResults", "SweepError", "SweepSpec", "SweepStatus", "Trial",
    "TrialStatus", "archive_sweep", "bootstrap_ci", "bootstrap_difference",
    "default_sweep_dir", "load_sweep", "parse_grid", "plan_trials", "render_status", "run_sweep", "run_sweeps", "summarize_sweep", "summarize_sweeps",
    "sweep_status",
]
