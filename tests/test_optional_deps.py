"""ray, wandb, tensorboard and minari are optional extras: the features that need one say which extra to
install (the component library itself never imports them at import time)."""
import sys

import pytest


def _logger(tmp_path):
    from torchrl_fmirl.training.loggers import make_logger

    make_logger("wandb", tmp_path, "x")


def _tensorboard(tmp_path):
    from torchrl_fmirl.training.loggers import make_logger

    make_logger("tensorboard", tmp_path, "x")


def _minari(tmp_path):
    from torchrl_fmirl.data.minari_io import from_minari

    from_minari("x")


def _ray(tmp_path):
    from torchrl_fmirl.training.collectors import make_collector

    make_collector(None, None, backend="ray", frames_per_batch=1, total_frames=1)


@pytest.mark.parametrize("module, call", [("wandb", _logger), ("tensorboard", _tensorboard), ("minari", _minari),
                                          ("ray", _ray)])
def test_a_missing_extra_is_named_with_its_install_command(tmp_path, monkeypatch, module, call):
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now fails as if it were not installed
    with pytest.raises(ImportError, match=rf'pip install "torchrl_fmirl\[{module}\]"'):
        call(tmp_path)


def test_the_components_import_without_the_extras():
    import subprocess

    code = ("import sys\nfor m in ('wandb', 'tensorboard', 'minari', 'ray'): sys.modules[m] = None\n"
            "import torchrl_fmirl, torchrl_fmirl.data, torchrl_fmirl.training\nprint('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


def test_importing_the_components_loads_no_config_or_plotting_stack():
    """The builders that read OmegaConf configs load on first use: `import torchrl_fmirl` must not pull in
    hydra, omegaconf or matplotlib (an eager import in the package root would), and the lazy names resolve."""
    import subprocess

    code = ("import sys, torchrl_fmirl\n"
            "heavy = [m for m in ('hydra', 'omegaconf', 'matplotlib', 'wandb') if m in sys.modules]\n"
            "assert not heavy, heavy\n"
            "assert 'build_discriminator' in dir(torchrl_fmirl)\n"
            "from torchrl_fmirl import components_from_config\n"
            "assert torchrl_fmirl.components_from_config is components_from_config\n"
            "try:\n    torchrl_fmirl.not_a_name\nexcept AttributeError as e:\n    print('ok', e)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.startswith("ok"), proc.stderr[-2000:]
    assert "not_a_name" in proc.stdout
