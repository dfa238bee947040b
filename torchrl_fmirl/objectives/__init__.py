"""TorchRL loss modules of FM-IRL and of the adversarial baselines."""
from torchrl_fmirl.objectives.adversarial_baselines import (
    AIRLDiscriminatorLoss,
    VAILDiscriminatorLoss,
    WAILDiscriminatorLoss,
)
from torchrl_fmirl.objectives.discriminator_loss import (
    AdversarialDiscriminatorLoss,
    FlowMatchingDiscriminatorLoss,
    discriminator_bce,
    interpolate_gradient_penalty,
    logit_gradient_penalty,
)
from torchrl_fmirl.objectives.ppo_loss import FMRegularizedPPOLoss
from torchrl_fmirl.objectives.regularization import (
    FMRegularizerMixin,
    GeneratedPairPool,
    actor_fm_regularization,
    deterministic_action,
    fm_regularization,
    policy_deterministic_action,
)
from torchrl_fmirl.objectives.sac_loss import FMRegularizedSACLoss

__all__ = [
    "AIRLDiscriminatorLoss",
    "AdversarialDiscriminatorLoss",
    "GeneratedPairPool",
    "FMRegularizedPPOLoss",
    "FMRegularizedSACLoss",
    "FMRegularizerMixin",
    "actor_fm_regularization",
    "FlowMatchingDiscriminatorLoss",
    "deterministic_action",
    "discriminator_bce",
    "fm_regularization",
    "interpolate_gradient_penalty",
    "logit_gradient_penalty",
    "policy_deterministic_action",
    "VAILDiscriminatorLoss",
    "WAILDiscriminatorLoss",
]
