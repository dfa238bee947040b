"""torchrl_fmirl: FM-IRL (flow-matching inverse reinforcement learning) as TorchRL components.

- :class:`FlowMatchingDiscriminator`: the teacher flow model (distance, discriminator, generator).
- :class:`FlowMatchingDiscriminatorLoss`: its BCE training loss (a torchrl ``LossModule``).
- :class:`FMRewardTransform`: writes the FM-IRL reward into TensorDicts (a torchrl ``Transform``).
- :class:`FMRegularizedPPOLoss`: ``ClipPPOLoss`` + the FM regularizer of the student.
- Baselines: GAIL, DRAIL, AIRL, WAIL, VAIL discriminators and losses behind one interface;
  :func:`make_discriminator` / :func:`make_discriminator_loss` / :func:`components_from_config`
  (from :mod:`torchrl_fmirl.training.components`).

The subpackages import one way only (``[tool.importlinter]`` in pyproject.toml, checked in CI);
this root only re-exports, and no subpackage imports it.

Every name here loads on first use (PEP 562): ``import torchrl_fmirl`` imports neither torch nor
torchrl, so a command-line tool, a config check or ``--help`` that only touches the package
pays for the stack it uses, and ``from torchrl_fmirl import FMRewardTransform`` costs what
``from torchrl_fmirl.transforms import FMRewardTransform`` does.
"""
import importlib
from typing import TYPE_CHECKING, Any

from torchrl_fmirl._version import __version__  # noqa: F401  (torchrl_fmirl.__version__)

if TYPE_CHECKING:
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
    from torchrl_fmirl.training.components import (
        components_from_config,
        make_discriminator,
        make_discriminator_loss,
        make_reward_transform,
    )
    from torchrl_fmirl.transforms import DiscountedReturnNormalization, FMRewardTransform

# public name -> the module it is imported from on first use
_LAZY = {
    **dict.fromkeys(("AIRLDiscriminator", "DRAILDiscriminator", "FlowMatchingDiscriminator", "GAILDiscriminator",
                     "VAILDiscriminator", "WAILDiscriminator"), "torchrl_fmirl.modules"),
    "make_student": "torchrl_fmirl.modules.student",
    **dict.fromkeys(("AdversarialDiscriminatorLoss", "AIRLDiscriminatorLoss", "FlowMatchingDiscriminatorLoss",
                     "FMRegularizedPPOLoss", "FMRegularizedSACLoss", "VAILDiscriminatorLoss",
                     "WAILDiscriminatorLoss"), "torchrl_fmirl.objectives"),
    **dict.fromkeys(("DiscountedReturnNormalization", "FMRewardTransform"), "torchrl_fmirl.transforms"),
    # these read OmegaConf configs, the only names here that import omegaconf
    **dict.fromkeys(("make_discriminator", "make_discriminator_loss", "make_reward_transform",
                     "components_from_config"), "torchrl_fmirl.training.components"),
}


# the subpackages, reachable as attributes after a bare `import torchrl_fmirl` (`torchrl_fmirl.modules.X`),
# as they were when the root imported them eagerly
_SUBPACKAGES = ("baselines", "data", "envs", "experts", "modules", "objectives", "testing", "training", "transforms")


def __getattr__(name: str) -> Any:
    if name in _SUBPACKAGES:
        value = importlib.import_module(f"{__name__}.{name}")  # importing it binds it here too
    else:
        module = _LAZY.get(name)
        if module is None:
            raise AttributeError(f"module 'torchrl_fmirl' has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBPACKAGES))


# literal, for the static readers (mypy, ruff, the API reference); a test holds it equal to _LAZY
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
    "make_discriminator",
    "make_discriminator_loss",
    "make_reward_transform",
    "components_from_config",
    "make_student",
]
