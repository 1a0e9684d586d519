"""Pipelines: the recipes' steps as library calls (Explore -> Discover -> Learn -> Evaluate for EDL, the MI
baselines, SMM), so that the recipes stay short and every step is reusable (studies, paper figures)."""
from edl_torchrl.options import EDLOptions, MIOptions, RunOptions, SMMOptions, run_settings

__all__ = ["EDLOptions", "MIOptions", "RunOptions", "SMMOptions", "run_settings"]
