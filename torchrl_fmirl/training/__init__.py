"""Recipe plumbing shared by the training scripts: checkpoints, evaluation, logging, export."""
from torchrl_fmirl.training.checkpoint import (
    CheckpointLoadError,
    load_checkpoint,
    load_checkpoint_with_fallback,
    load_replay_buffer,
    rng_state,
    save_checkpoint,
    save_replay_buffer,
    set_rng_state,
)
from torchrl_fmirl.training.evaluation import evaluate_policy
from torchrl_fmirl.training.export import DeployedPolicy, UnsafeStudentError, check_student_file, export_student, load_student
from torchrl_fmirl.training.loggers import make_logger, plot_learning_curve

__all__ = [
    "CheckpointLoadError",
    "DeployedPolicy",
    "UnsafeStudentError",
    "check_student_file",
    "load_checkpoint_with_fallback",
    "evaluate_policy",
    "export_student",
    "load_checkpoint",
    "load_replay_buffer",
    "load_student",
    "make_logger",
    "plot_learning_curve",
    "rng_state",
    "save_checkpoint",
    "save_replay_buffer",
    "set_rng_state",
]
