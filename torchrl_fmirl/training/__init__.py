"""Recipe plumbing shared by the training scripts: checkpoints, evaluation, logging, export, and
the config-driven builders of the discriminator, its loss and reward transform
(:mod:`torchrl_fmirl.training.components`), the registry of discriminator kinds they read
(:mod:`torchrl_fmirl.training.discriminator_kinds`) and the kinds' typed config sections
(:mod:`torchrl_fmirl.training.discriminator_configs`). The top layer of the package: nothing below imports it."""
from torchrl_fmirl.training.atomic_files import CheckpointWriteError
from torchrl_fmirl.training.checkpoint import (
    CheckpointLoadError,
    load_checkpoint,
    load_checkpoint_with_fallback,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_fmirl.training.components import (
    DiscriminatorComponents,
    check_generator_fitted,
    components_from_config,
    config_options,
    discriminator_input,
    discriminator_kind,
    make_discriminator,
    make_discriminator_loss,
    make_reward_transform,
    policy_log_prob,
)
from torchrl_fmirl.training.config_schema import register_config_resolvers
from torchrl_fmirl.training.discriminator_configs import (
    DISCRIMINATOR_CONFIGS,
    AIRLDiscriminatorConfig,
    DiscriminatorConfig,
    DRAILDiscriminatorConfig,
    FMDiscriminatorConfig,
    GAILDiscriminatorConfig,
    VAILDiscriminatorConfig,
    WAILDiscriminatorConfig,
    register_discriminator_configs,
)
from torchrl_fmirl.training.discriminator_kinds import (
    DISCRIMINATOR_KINDS,
    ConfigKey,
    DiscriminatorKind,
    register_discriminator_kind,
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
from torchrl_fmirl.training.replay_checkpoint import (
    ReplayBufferMismatchError,
    find_paired_replay_buffer,
    load_paired_replay_buffer,
    load_replay_buffer,
    save_checkpoint_and_replay_buffer,
    save_replay_buffer,
)

register_discriminator_configs()  # the recipes' `discriminator=<kind>` options (Hydra's ConfigStore)
register_config_resolvers()  # ${lower:...} of the recipes' yaml

__all__ = [
    "DISCRIMINATOR_CONFIGS",
    "DISCRIMINATOR_KINDS",
    "ConfigKey",
    "DiscriminatorKind",
    "register_discriminator_kind",
    "AIRLDiscriminatorConfig",
    "DiscriminatorConfig",
    "DRAILDiscriminatorConfig",
    "FMDiscriminatorConfig",
    "GAILDiscriminatorConfig",
    "VAILDiscriminatorConfig",
    "WAILDiscriminatorConfig",
    "CheckpointLoadError",
    "CheckpointWriteError",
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
    "make_discriminator",
    "make_discriminator_loss",
    "make_reward_transform",
    "check_generator_fitted",
    "components_from_config",
    "config_options",
    "discriminator_input",
    "discriminator_kind",
    "policy_log_prob",
]
