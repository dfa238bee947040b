"""Baselines of the paper (Appendix G): the behaviour-cloning policies FP and DP."""
from torchrl_fmirl.baselines.bc import (
    DiffusionActionModel,
    DiffusionBCLoss,
    DiffusionBCPolicy,
    FlowMatchingActionModel,
    FlowMatchingBCLoss,
    FlowMatchingBCPolicy,
    StateConditionedField,
    acting_deterministically,
    make_bc_loss,
    make_bc_policy,
    make_beta_schedule,
)

__all__ = [
    "DiffusionActionModel",
    "DiffusionBCLoss",
    "DiffusionBCPolicy",
    "FlowMatchingActionModel",
    "FlowMatchingBCLoss",
    "FlowMatchingBCPolicy",
    "StateConditionedField",
    "acting_deterministically",
    "make_bc_loss",
    "make_bc_policy",
    "make_beta_schedule",
]
