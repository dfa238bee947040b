"""The recipes' loggers (torchrl's, through ``make_logger``): every backend writes under the run
directory, takes the recipe's nested config, and gets one ``log_metrics`` call per logged row."""
from __future__ import annotations

import pytest
from torchrl.record.loggers import Logger

from torchrl_fmirl.training.loggers import LOGGER_BACKENDS, close_logger, flat_hparams, make_logger
from torchrl_fmirl.training.run import TrainingRun

CONFIG = {"seed": 0, "ppo": {"lr": 3e-4, "hidden_sizes": [64, 64]}, "demos": {"fraction": None, "name": "hopper"}}


def test_flat_hparams_are_dotted_scalars():
    """Catches a nested or list-valued config handed to tensorboard, whose add_hparams refuses it."""
    assert flat_hparams(CONFIG) == {"seed": 0, "ppo.lr": 3e-4, "ppo.hidden_sizes": "[64, 64]",
                                    "demos.fraction": "None", "demos.name": "hopper"}


def test_tensorboard_jobs_each_write_their_scalars_and_config(tmp_path):
    """Catches the backend refused (it was), a recipe config that add_hparams cannot take, and two
    jobs of a sweep sharing one event file."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    for job, value in (("job0", 1.5), ("job1", 2.5)):
        logger = make_logger("tensorboard", tmp_path / job, "exp", config=CONFIG)
        logger.log_metrics({"eval/return_mean": value, "train/loss": 0.25}, step=3)
        close_logger(logger)
        events = EventAccumulator(str(tmp_path / job / "logs" / "exp"))
        events.Reload()
        assert set(events.Tags()["scalars"]) == {"eval/return_mean", "train/loss"}, job
        assert [(e.step, e.value) for e in events.Scalars("eval/return_mean")] == [(3, value)]
    assert "tensorboard" in LOGGER_BACKENDS


def test_an_unknown_backend_names_the_known_ones(tmp_path):
    with pytest.raises(ValueError, match="'csv', 'wandb', 'tensorboard'"):
        make_logger("mlflow-ish", tmp_path, "exp")


class _Recorder(Logger):
    def __init__(self):
        self.calls = []

    def log_metrics(self, metrics, step=None, **kwargs):
        self.calls.append((dict(metrics), step))

    def log_scalar(self, name, value, step=None):
        raise AssertionError("one row is one log_metrics call, not a call per key")

    def _create_experiment(self):
        return None

    def log_video(self, *args, **kwargs): ...

    def log_hparams(self, *args, **kwargs): ...

    def log_histogram(self, *args, **kwargs): ...


class _Ledger(set):
    def add(self, step, key):  # the SentLedger interface
        super().add((step, key))


def test_a_training_row_is_one_log_metrics_call_without_what_was_sent_before():
    """Catches one wandb history step per key (every scalar its own ``log`` call) and a resumed
    run resending the (step, key) pairs an earlier process sent."""
    run = TrainingRun.__new__(TrainingRun)
    run.logger, run._sent = _Recorder(), None
    run._log({"eval/return_mean": 1.0, "train/loss": 2}, step=5)
    assert run.logger.calls == [({"eval/return_mean": 1.0, "train/loss": 2.0}, 5)]
    run.logger.calls.clear()
    run._sent = _Ledger({(7, "eval/return_mean")})
    run._log({"eval/return_mean": 1.0, "train/loss": 2.0}, step=7)
    run._log({"eval/return_mean": 3.0}, step=7)
    assert run.logger.calls == [({"train/loss": 2.0}, 7)]
