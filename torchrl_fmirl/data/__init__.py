"""Expert demonstrations: one on-disk format (tensordict memmap + JSON metadata)."""
from torchrl_fmirl.data.collect import collect_episodes
from torchrl_fmirl.data.coverage import coverage_scenarios, subset_by_coverage
from torchrl_fmirl.data.demonstrations import (
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    demonstration_score,
    episode_final_success,
    episode_returns,
    load_demonstrations,
    save_demonstrations,
    validate_demonstrations,
)
from torchrl_fmirl.data.manifest import demonstration_digest
from torchrl_fmirl.data.store import available_demonstrations, load_metadata
from torchrl_fmirl.data.subsets import subset_demonstrations, subset_options

__all__ = [
    "collect_episodes",
    "OPTIONAL_KEYS",
    "REQUIRED_KEYS",
    "available_demonstrations",
    "demonstration_digest",
    "demonstration_score",
    "episode_final_success",
    "episode_returns",
    "load_demonstrations",
    "load_metadata",
    "save_demonstrations",
    "subset_demonstrations",
    "subset_options",
    "coverage_scenarios",
    "subset_by_coverage",
    "validate_demonstrations",
]
