"""TorchRL transforms: the FM-IRL reward and the discounted-return reward normalization."""
from torchrl_fmirl.transforms.fm_reward import (
    FMRewardTransform,
    airl_reward,
    gail_reward,
    raw_reward,
    wail_reward,
)
from torchrl_fmirl.transforms.reward_normalization import DiscountedReturnNormalization

__all__ = ["DiscountedReturnNormalization", "FMRewardTransform", "airl_reward", "gail_reward", "raw_reward",
           "wail_reward"]
