"""TorchRL loss modules of FM-IRL."""
from torchrl_fmirl.objectives.discriminator_loss import (
    AdversarialDiscriminatorLoss,
    FlowMatchingDiscriminatorLoss,
    discriminator_bce,
    logit_gradient_penalty,
)
from torchrl_fmirl.objectives.ppo_loss import FMRegularizedPPOLoss
from torchrl_fmirl.objectives.regularization import (
    GeneratedPairPool,
    deterministic_action,
    fm_regularization,
    policy_deterministic_action,
)

__all__ = [
    "AdversarialDiscriminatorLoss",
    "GeneratedPairPool",
    "FMRegularizedPPOLoss",
    "FlowMatchingDiscriminatorLoss",
    "deterministic_action",
    "discriminator_bce",
    "fm_regularization",
    "logit_gradient_penalty",
    "policy_deterministic_action",
]
