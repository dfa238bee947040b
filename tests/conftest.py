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


@pytest.fixture
def broken_compile(monkeypatch):
    """``torch.compile`` as where inductor cannot compile (e.g. no C++ compiler): the compiled
    function raises when called."""
    def compile_that_fails(fn, **kwargs):
        def run(*args, **kw):
            raise RuntimeError("no C++ compiler")
        return run

    monkeypatch.setattr(torch, "compile", compile_that_fails)
