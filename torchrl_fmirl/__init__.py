"""torchrl_fmirl: FM-IRL (flow-matching inverse reinforcement learning) as TorchRL components.

- :class:`FlowMatchingDiscriminator`: the teacher flow model (distance, discriminator, generator).
- :class:`FlowMatchingDiscriminatorLoss`: its BCE training loss (a torchrl ``LossModule``).
- :class:`FMRewardTransform`: writes the FM-IRL reward into TensorDicts (a torchrl ``Transform``).
- :class:`FMRegularizedPPOLoss`: ``ClipPPOLoss`` + the FM regularizer of the student.
- Baselines: GAIL, DRAIL, AIRL, WAIL, VAIL discriminators and losses behind one interface;
  :func:`build_discriminator` / :func:`build_discriminator_loss` / :func:`components_from_config`
  (from :mod:`torchrl_fmirl.training.components`).

The subpackages import one way only (``[tool.importlinter]`` in pyproject.toml, checked in CI);
this root only re-exports, and no subpackage imports it.
"""
import importlib
from typing import TYPE_CHECKING, Any

from torchrl_fmirl._version import __version__  # noqa: F401  (torchrl_fmirl.__version__)
from torchrl_fmirl.modules import (
    AIRLDiscriminator,
    DRAILDiscriminator,
    FlowMatchingDiscriminator,
    GAILDiscriminator,
    VAILDiscriminator,
    WAILDiscriminator,
)
from torchrl_fmirl.modules.student import make_student
from torchrl_fmirl.objectives import (
    AdversarialDiscriminatorLoss,
    AIRLDiscriminatorLoss,
    FlowMatchingDiscriminatorLoss,
    FMRegularizedPPOLoss,
    FMRegularizedSACLoss,
    VAILDiscriminatorLoss,
    WAILDiscriminatorLoss,
)
from torchrl_fmirl.transforms import DiscountedReturnNormalization, FMRewardTransform

if TYPE_CHECKING:
    from torchrl_fmirl.training.components import (
        build_discriminator,
        build_discriminator_loss,
        build_reward_transform,
        components_from_config,
    )

# The config-driven builders read OmegaConf configs: they load on first use, so that
# ``import torchrl_fmirl`` (the components alone) does not import omegaconf or hydra.
_LAZY = {
    "build_discriminator": "torchrl_fmirl.training.components",
    "build_discriminator_loss": "torchrl_fmirl.training.components",
    "build_reward_transform": "torchrl_fmirl.training.components",
    "components_from_config": "torchrl_fmirl.training.components",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'torchrl_fmirl' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "AIRLDiscriminator",
    "AIRLDiscriminatorLoss",
    "AdversarialDiscriminatorLoss",
    "DRAILDiscriminator",
    "GAILDiscriminator",
    "DiscountedReturnNormalization",
    "FMRegularizedPPOLoss",
    "FMRegularizedSACLoss",
    "FMRewardTransform",
    "FlowMatchingDiscriminator",
    "FlowMatchingDiscriminatorLoss",
    "VAILDiscriminator",
    "VAILDiscriminatorLoss",
    "WAILDiscriminator",
    "WAILDiscriminatorLoss",
    "build_discriminator",
    "build_discriminator_loss",
    "build_reward_transform",
    "components_from_config",
    "make_student",
]
