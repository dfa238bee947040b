"""The recipes' loggers (torchrl's, through ``make_logger``): every backend writes under the run
directory, takes the recipe's nested config, and gets one ``log_metrics`` call per logged row."""
from __future__ import annotations

import pytest
from torchrl.record.loggers import Logger

from torchrl_fmirl.training.loggers import LOGGER_BACKENDS, RowLogger, close_logger, flat_hparams, make_logger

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


def test_a_row_is_one_log_metrics_call_and_a_resumed_process_skips_what_was_sent(tmp_path):
    """Catches one wandb history step per key (every scalar its own ``log`` call) and a resumed
    run (TrainingRun or recipes/bc.py, a second process on the same run directory) resending the
    (step, key) pairs its killed predecessor sent to a backend that cannot drop rows."""
    first = RowLogger(_Recorder(), "tensorboard", tmp_path)
    first.log({"eval/return_mean": 1.0, "train/loss": 2}, step=5)
    first.log({"eval/return_mean": 1.5}, step=7)
    assert first.logger.calls == [({"eval/return_mean": 1.0, "train/loss": 2.0}, 5), ({"eval/return_mean": 1.5}, 7)]
    again = RowLogger(_Recorder(), "tensorboard", tmp_path)  # the resumed process redoes steps 5 and 7
    again.log({"eval/return_mean": 1.0, "train/loss": 2.0}, step=5)
    again.log({"eval/return_mean": 1.5, "train/loss": 2.5}, step=7)
    again.log({"eval/return_mean": 3.0}, step=9)
    assert again.logger.calls == [({"train/loss": 2.5}, 7), ({"eval/return_mean": 3.0}, 9)]
    csv = RowLogger(_Recorder(), "csv", tmp_path / "csv")  # CSV rows are truncated on resume: no ledger
    csv.log({"a": 1.0}, step=5)
    csv.log({"a": 1.0}, step=5)
    assert len(csv.logger.calls) == 2 and not (tmp_path / "csv" / "logs").exists()
    RowLogger(None, "wandb", tmp_path / "off").log({"a": 1.0}, step=1)  # logger.backend=none: nothing, no file
    assert not (tmp_path / "off").exists()
