"""torchrl_fmirl: FM-IRL (flow-matching inverse reinforcement learning) as TorchRL components.

- :class:`FlowMatchingDiscriminator`: the teacher flow model (distance, discriminator, generator).
- :class:`FlowMatchingDiscriminatorLoss`: its BCE training loss (a torchrl ``LossModule``).
- :class:`FMRewardTransform`: writes the FM-IRL reward into TensorDicts (a torchrl ``Transform``).
- :class:`FMRegularizedPPOLoss`: ``ClipPPOLoss`` + the FM regularizer of the student.
"""
from torchrl_fmirl.modules import DRAILDiscriminator, FlowMatchingDiscriminator, GAILDiscriminator
from torchrl_fmirl.modules.student import make_student
from torchrl_fmirl.objectives import AdversarialDiscriminatorLoss, FlowMatchingDiscriminatorLoss, FMRegularizedPPOLoss
from torchrl_fmirl.transforms import DiscountedReturnNormalization, FMRewardTransform

__version__ = "0.1.0"

__all__ = [
    "AdversarialDiscriminatorLoss",
    "DRAILDiscriminator",
    "GAILDiscriminator",
    "DiscountedReturnNormalization",
    "FMRegularizedPPOLoss",
    "FMRewardTransform",
    "FlowMatchingDiscriminator",
    "FlowMatchingDiscriminatorLoss",
    "make_student",
]
