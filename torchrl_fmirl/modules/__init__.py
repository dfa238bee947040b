"""Networks: the teacher flow model (vector field, path, ODE, discriminator) and the student."""
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator
from torchrl_fmirl.modules.drail import DRAILDiscriminator
from torchrl_fmirl.modules.gail import GAILDiscriminator
from torchrl_fmirl.modules.flow_path import interpolate, sample_times, target_velocity
from torchrl_fmirl.modules.ode import integrate
from torchrl_fmirl.modules.vector_field import ConditionalVectorField, SinusoidalTimeEmbedding

__all__ = [
    "ConditionalVectorField",
    "DRAILDiscriminator",
    "GAILDiscriminator",
    "StateActionDiscriminator",
    "FlowMatchingDiscriminator",
    "SinusoidalTimeEmbedding",
    "integrate",
    "interpolate",
    "sample_times",
    "target_velocity",
]
