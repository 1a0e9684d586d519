"""Stages: plain functions taking components and a dataclass config, returning an artifact with save/load."""
from edl_torchrl.stages.discovery import DiscoverArtifact, DiscoverConfig, FixedCentroids, MovedGoals, as_states, discover
from edl_torchrl.stages.kmeans import KMeansLayout, discover_kmeans
from edl_torchrl.stages.layouts import DISCOVERY_METHODS, DiscoveryMethod, SkillLayout, discovery_method
from edl_torchrl.stages.exploration import (box_prior, check_memmap, explore_oracle, explore_random, load_states,
                                           save_states)
from edl_torchrl.stages.smm import SMMArtifact, SMMConfig, SMMLearner, SMMSpeed, explore_smm, make_smm_replay_buffer
from edl_torchrl.stages.learn_components import (
    AdvantageEstimator,
    EpochRecorder,
    LearnComponents,
    PPOUpdater,
    RewardModelTrainer,
)
from edl_torchrl.stages.metra import MetraConfig, MetraLearner, MetraResult, train_metra
from edl_torchrl.stages.runner import RunMismatchError, StageRunner
from edl_torchrl.stages.sibling_rivalry import SR_HIDDEN_SIZES, SiblingOutcome, SiblingRivalry, sibling_outcome
from edl_torchrl.stages.learning import (
    BatchSource,
    CollectorSource,
    LearnConfig,
    LearnResult,
    learn,
    make_ppo_loss,
    sample_task_goals,
)

__all__ = [
    "BatchSource",
    "CollectorSource",
    "LearnConfig",
    "LearnResult",
    "LearnComponents",
    "AdvantageEstimator",
    "EpochRecorder",
    "PPOUpdater",
    "RewardModelTrainer",
    "learn",
    "RunMismatchError",
    "StageRunner",
    "SR_HIDDEN_SIZES",
    "SiblingOutcome",
    "SiblingRivalry",
    "sibling_outcome",
    "make_ppo_loss",
    "sample_task_goals",
    "DiscoverArtifact",
    "DiscoverConfig",
    "FixedCentroids",
    "MovedGoals",
    "KMeansLayout",
    "discover_kmeans",
    "DISCOVERY_METHODS",
    "DiscoveryMethod",
    "SkillLayout",
    "discovery_method",
    "as_states",
    "discover",
    "SMMArtifact",
    "SMMConfig",
    "SMMSpeed",
    "explore_oracle",
    "explore_random",
    "explore_smm",
    "load_states",
    "make_smm_replay_buffer",
    "save_states",
    "check_memmap",
    "box_prior",
    "SMMLearner",
    "MetraConfig",
    "MetraLearner",
    "MetraResult",
    "train_metra",
]
