"""Baselines of the paper (Appendix G): the behaviour-cloning policies FP and DP, and the
online-updated FM policies of the case study (Section 4.4): FM-PPO, FM-A2C and FPO."""
from torchrl_fmirl.baselines.action_models import (
    DiffusionActionModel,
    DiffusionBCPolicy,
    FlowMatchingActionModel,
    FlowMatchingBCPolicy,
    StateConditionedField,
    acting_deterministically,
    make_beta_schedule,
)
from torchrl_fmirl.baselines.bc import DDPMBCLoss, FlowMatchingBCLoss, make_bc_loss, make_bc_policy
from torchrl_fmirl.baselines.fm_density import cfm_losses, flow_log_prob, rademacher_probes
from torchrl_fmirl.baselines.fm_policy import (
    FlowMatchingActionSampler,
    FlowMatchingRLPolicy,
    flow_model_of,
    make_action_value_network,
)
from torchrl_fmirl.baselines.fm_policy_losses import FMA2CLoss, FMPPOLoss, FPOLoss, make_fm_policy_loss

__all__ = [
    "DiffusionActionModel",
    "DDPMBCLoss",
    "DiffusionBCPolicy",
    "FMA2CLoss",
    "FMPPOLoss",
    "FPOLoss",
    "FlowMatchingActionModel",
    "FlowMatchingActionSampler",
    "FlowMatchingBCLoss",
    "FlowMatchingBCPolicy",
    "FlowMatchingRLPolicy",
    "StateConditionedField",
    "acting_deterministically",
    "cfm_losses",
    "flow_log_prob",
    "flow_model_of",
    "make_action_value_network",
    "make_bc_loss",
    "make_bc_policy",
    "make_beta_schedule",
    "make_fm_policy_loss",
    "rademacher_probes",
]
