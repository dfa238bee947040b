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


def test_importing_the_package_loads_nothing_but_its_version():
    """Every public name of the root loads on first use: `import torchrl_fmirl` must import neither
    torch, torchrl, mujoco nor the config and plotting stacks (an eager import in the root would), it
    takes well under a second, and the lazy names resolve to the subpackages' objects."""
    import subprocess

    code = ("import sys, time\n"
            "t = time.perf_counter()\nimport torchrl_fmirl\nseconds = time.perf_counter() - t\n"
            "heavy = [m for m in ('torch', 'torchrl', 'tensordict', 'numpy', 'mujoco', 'gymnasium', 'hydra',\n"
            "                     'omegaconf', 'matplotlib', 'wandb') if m in sys.modules]\n"
            "assert not heavy, heavy\n"
            "assert seconds < 1.0, seconds\n"
            "assert 'make_discriminator' in dir(torchrl_fmirl) and 'FMRewardTransform' in dir(torchrl_fmirl)\n"
            "from torchrl_fmirl import FMRewardTransform, components_from_config\n"
            "from torchrl_fmirl.transforms import FMRewardTransform as direct\n"
            "assert FMRewardTransform is direct and torchrl_fmirl.components_from_config is components_from_config\n"
            "import torchrl_fmirl.modules\n"
            "assert torchrl_fmirl.modules.FlowMatchingDiscriminator is torchrl_fmirl.FlowMatchingDiscriminator\n"
            "try:\n    torchrl_fmirl.not_a_name\nexcept AttributeError as e:\n    print('ok', e)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.startswith("ok"), proc.stderr[-2000:]
    assert "not_a_name" in proc.stdout


def test_a_bare_import_reaches_the_subpackages_as_attributes():
    """``import torchrl_fmirl`` then ``torchrl_fmirl.objectives.X``, as when the root imported the
    subpackages eagerly: each subpackage loads on first access, and every folder of the package is one."""
    import subprocess
    from pathlib import Path

    import torchrl_fmirl

    folders = sorted(p.parent.name for p in Path(torchrl_fmirl.__file__).parent.glob("*/__init__.py"))
    assert sorted(torchrl_fmirl._SUBPACKAGES) == folders
    code = ("import sys, torchrl_fmirl\nassert 'torchrl_fmirl.objectives' not in sys.modules\n"
            "loss = torchrl_fmirl.objectives.FlowMatchingDiscriminatorLoss\n"
            "assert loss is torchrl_fmirl.FlowMatchingDiscriminatorLoss and 'objectives' in dir(torchrl_fmirl)\n"
            "print('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


def test_the_root_exports_exactly_its_lazy_names():
    """``__all__`` is a literal for the static readers (mypy, the API reference) and ``_LAZY`` is what
    resolves: a name added to one and not the other is either unimportable or undocumented."""
    import torchrl_fmirl

    assert sorted(torchrl_fmirl.__all__) == sorted(torchrl_fmirl._LAZY)
    exported = {}
    exec("from torchrl_fmirl import *", exported)  # noqa: S102
    assert set(torchrl_fmirl.__all__) <= set(exported)


def test_the_readme_components_snippet_runs_with_the_core_dependencies_only():
    """The README's component example (the first ``python`` block) in a fresh interpreter where the
    extras and the recipes' config and plotting stacks cannot be imported: the components need only
    the core dependencies."""
    import re
    import subprocess
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    snippet = re.findall(r"```python\n(.*?)```", readme, flags=re.S)[0]
    assert "from torchrl_fmirl import" in snippet
    blocked = ("wandb", "tensorboard", "minari", "ray", "hydra", "omegaconf", "matplotlib", "tqdm")
    code = (f"import sys\nfor m in {blocked!r}: sys.modules[m] = None\n" + snippet
            + "\nimport math\nassert math.isfinite(losses['loss_discriminator'].item())\n"
              "assert batch['next', 'reward'].isfinite().all()\nprint('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-3000:]
