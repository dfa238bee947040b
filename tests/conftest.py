import pytest
import torch

import torchrl_fmirl.training  # noqa: F401  (registers the recipes' config groups in Hydra's ConfigStore)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield


def pytest_configure(config):
    # the tests' networks are tiny: one thread is as fast and avoids oversubscribing the two
    # cores when other processes (recipe subprocesses, background runs) share the machine
    torch.set_num_threads(1)
