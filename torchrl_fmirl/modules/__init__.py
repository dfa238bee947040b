"""Networks: the teacher flow model (vector field, path, ODE, discriminator), the baselines'
discriminators (GAIL, DRAIL, AIRL, WAIL, VAIL) and their factory, and the student."""
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator
from torchrl_fmirl.modules.drail import DRAILDiscriminator
from torchrl_fmirl.modules.gail import GAILDiscriminator
from torchrl_fmirl.modules.airl import AIRLDiscriminator
from torchrl_fmirl.modules.vail import VAILDiscriminator
from torchrl_fmirl.modules.wail import WAILDiscriminator
from torchrl_fmirl.modules.flow_path import interpolate, sample_times, target_velocity
from torchrl_fmirl.modules.ode import integrate
from torchrl_fmirl.modules.vector_field import ConditionalVectorField, SinusoidalTimeEmbedding

# last: the factory imports the losses and the reward transform, which import the modules above
from torchrl_fmirl.modules.factory import (  # noqa: E402
    DiscriminatorComponents,
    build_discriminator,
    build_discriminator_loss,
    build_reward_transform,
    components_from_config,
    config_options,
    discriminator_input,
    discriminator_kind,
    policy_log_prob,
)

__all__ = [
    "AIRLDiscriminator",
    "ConditionalVectorField",
    "DRAILDiscriminator",
    "DiscriminatorComponents",
    "GAILDiscriminator",
    "StateActionDiscriminator",
    "FlowMatchingDiscriminator",
    "SinusoidalTimeEmbedding",
    "VAILDiscriminator",
    "WAILDiscriminator",
    "build_discriminator",
    "build_discriminator_loss",
    "build_reward_transform",
    "components_from_config",
    "config_options",
    "discriminator_input",
    "discriminator_kind",
    "integrate",
    "interpolate",
    "policy_log_prob",
    "sample_times",
    "target_velocity",
]
