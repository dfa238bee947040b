"""Networks: the teacher flow model (vector field, path, ODE, discriminator), the baselines'
discriminators (GAIL, DRAIL, AIRL, WAIL, VAIL), and the student. Building a discriminator with
its loss and reward transform (by kind, or from the recipe's config) is
:mod:`torchrl_fmirl.training.components`: this layer imports no ``objectives``, ``transforms``
or ``training``."""
from torchrl_fmirl.modules.airl import AIRLDiscriminator
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator
from torchrl_fmirl.modules.drail import DRAILDiscriminator
from torchrl_fmirl.modules.flow_path import interpolate, sample_times, target_velocity
from torchrl_fmirl.modules.gail import GAILDiscriminator
from torchrl_fmirl.modules.ode import integrate
from torchrl_fmirl.modules.vail import VAILDiscriminator
from torchrl_fmirl.modules.vector_field import ConditionalVectorField, SinusoidalTimeEmbedding
from torchrl_fmirl.modules.wail import WAILDiscriminator

__all__ = [
    "AIRLDiscriminator",
    "ConditionalVectorField",
    "DRAILDiscriminator",
    "GAILDiscriminator",
    "StateActionDiscriminator",
    "FlowMatchingDiscriminator",
    "SinusoidalTimeEmbedding",
    "VAILDiscriminator",
    "WAILDiscriminator",
    "integrate",
    "interpolate",
    "sample_times",
    "target_velocity",
]
