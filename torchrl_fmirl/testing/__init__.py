"""Synthetic data for testing pipelines built with torchrl_fmirl's components."""
from torchrl_fmirl.testing.synthetic import (
    eight_gaussians,
    make_discriminator_batch,
    make_rollout,
    make_transitions,
    roc_auc,
)

__all__ = ["eight_gaussians", "make_discriminator_batch", "make_rollout", "make_transitions", "roc_auc"]
