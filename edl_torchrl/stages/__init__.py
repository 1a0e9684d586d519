"""Stages: plain functions taking components and a dataclass config, returning an artifact with save/load."""
from edl_torchrl.stages.discovery import DiscoverArtifact, DiscoverConfig, FixedCentroids, as_states, discover
from edl_torchrl.stages.exploration import (
    SMMArtifact,
    SMMConfig,
    explore_oracle,
    explore_random,
    explore_smm,
    load_states,
    make_smm_replay_buffers,
    save_states,
)
from edl_torchrl.stages.learning import (
    BatchSource,
    CollectorSource,
    LearnConfig,
    LearnResult,
    SkillEvaluator,
    learn,
    make_ppo_loss,
    sample_task_goals,
)

__all__ = [
    "BatchSource",
    "CollectorSource",
    "LearnConfig",
    "LearnResult",
    "SkillEvaluator",
    "learn",
    "make_ppo_loss",
    "sample_task_goals",
    "DiscoverArtifact",
    "DiscoverConfig",
    "FixedCentroids",
    "as_states",
    "discover",
    "SMMArtifact",
    "SMMConfig",
    "explore_oracle",
    "explore_random",
    "explore_smm",
    "load_states",
    "make_smm_replay_buffers",
    "save_states",
]
