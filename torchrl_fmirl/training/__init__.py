"""Recipe plumbing shared by the training scripts: checkpoints, evaluation, logging, export, and
the config-driven builders of the discriminator, its loss and reward transform
(:mod:`torchrl_fmirl.training.components`). The top layer of the package: nothing below imports it."""
from torchrl_fmirl.training.checkpoint import (
    CheckpointLoadError,
    ReplayBufferMismatchError,
    find_paired_replay_buffer,
    load_checkpoint,
    load_checkpoint_with_fallback,
    load_paired_replay_buffer,
    load_replay_buffer,
    rng_state,
    save_checkpoint,
    save_checkpoint_and_replay_buffer,
    save_replay_buffer,
    set_rng_state,
)
from torchrl_fmirl.training.components import (
    DiscriminatorComponents,
    build_discriminator,
    build_discriminator_loss,
    build_reward_transform,
    check_generator_fitted,
    components_from_config,
    config_options,
    discriminator_input,
    discriminator_kind,
    policy_log_prob,
)
from torchrl_fmirl.training.evaluation import evaluate_policy
from torchrl_fmirl.training.export import (
    DeployedPolicy,
    UnsafeStudentError,
    check_student_file,
    export_student,
    load_student,
)
from torchrl_fmirl.training.loggers import make_logger, plot_learning_curve

__all__ = [
    "CheckpointLoadError",
    "DeployedPolicy",
    "ReplayBufferMismatchError",
    "UnsafeStudentError",
    "check_student_file",
    "load_checkpoint_with_fallback",
    "evaluate_policy",
    "export_student",
    "find_paired_replay_buffer",
    "load_checkpoint",
    "load_paired_replay_buffer",
    "load_replay_buffer",
    "load_student",
    "make_logger",
    "plot_learning_curve",
    "rng_state",
    "save_checkpoint",
    "save_checkpoint_and_replay_buffer",
    "save_replay_buffer",
    "set_rng_state",
    "DiscriminatorComponents",
    "build_discriminator",
    "build_discriminator_loss",
    "build_reward_transform",
    "check_generator_fitted",
    "components_from_config",
    "config_options",
    "discriminator_input",
    "discriminator_kind",
    "policy_log_prob",
]
