"""The recipes' command line: ``--resume RUN_DIR`` rewritten into the run's recorded overrides
(each checked against the recipe's schema, never code from the run directory), ``--config-dir``,
``--help``'s extra lines, whether a config error ends the command with one line, and the command
that reproduces this process (:func:`reproducing_command`)."""
from __future__ import annotations

import inspect
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from torchrl_fmirl.training.recipe_configs import resume_mutable_keys
from torchrl_fmirl.training.run_dir import acquire_run_lock, claim_run_dir, holds_a_checkpoint, request_resume


def recipe_cli(main: Callable[[], Any], recipe: str) -> None:
    """A recipe's console command (``fmirl-ppo`` ...): ``--resume RUN_DIR`` rewritten into the
    run's saved overrides (and its ``--config-dir``), then the recipe's Hydra ``main``."""
    global _FROM_CLI
    os.environ.setdefault("WANDB_SILENT", "true")
    if any(a in ("--help", "-h") for a in sys.argv[1:]):  # Hydra's own would list every recipe's groups
        print(recipe_help(recipe, _recipe_config_dir(main), sys.argv[1:]))
        return
    sys.argv = rewrite_resume_flag(sys.argv, recipe=recipe)
    _FROM_CLI = True
    main()


def resume_help(recipe: str) -> str:
    """The lines ``--help`` prints before Hydra's own: the flags the command adds to Hydra's."""
    command = f"fmirl-{recipe.replace('fmirl_', '').replace('_rl', '').replace('_', '-')}"
    return (f"{command} (python recipes/{recipe}.py) [--resume RUN_DIR] [--config-dir DIR] [KEY=VALUE ...]\n\n"
            "  --resume RUN_DIR   continue a killed run from its last good checkpoint, with the overrides it\n"
            "                     was started with (further KEY=VALUE overrides may change e.g. the logger)\n"
            "  --config-dir DIR   a folder of task presets of your own (task=<name>); a run started with one\n"
            "                     names it again on --resume\n")


def _recipe_config_dir(main: Callable[[], Any]) -> Path:
    """The ``config`` folder beside the recipe file whose ``hydra.main`` ``main`` is."""
    return Path(inspect.getfile(inspect.unwrap(main))).resolve().parent / "config"


def recipe_help(recipe: str, config_dir: str | os.PathLike, argv: Sequence[str] = (),
                usage: str | None = None) -> str:
    """``--help``: the command's flags (``usage``; default :func:`resume_help`), the config groups
    this recipe selects (``GROUPS`` of the schema) with their options, and the config composed
    with the ``KEY=VALUE`` overrides in ``argv`` (``--config-dir DIR`` adds that folder's
    presets). The recipes share one config folder, so Hydra's own help would also list the other
    recipes' groups; the student's section (``student``) is each recipe's own: its one option.
    ``--hydra-help`` still prints Hydra's flags."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from torchrl_fmirl.training.config_schema import GROUPS

    overrides, extra = [], None
    args = list(argv)
    for i, a in enumerate(args):
        if a in ("--config-dir", "-cd") and i + 1 < len(args):
            extra = args[i + 1]
        elif a.startswith("--config-dir="):
            extra = a.split("=", 1)[1]
        elif not a.startswith("-") and "=" in a and (i == 0 or args[i - 1] not in ("--config-dir", "-cd", "--resume")):
            overrides.append(a)
    if extra is not None:
        overrides.append(f"hydra.searchpath=[file://{Path(extra).resolve()}]")
    with initialize_config_dir(config_dir=str(Path(config_dir).resolve()), version_base="1.3"):
        cfg = compose(config_name=recipe, overrides=overrides, return_hydra_config=True)
        loader = GlobalHydra.instance().config_loader()
        choices = cfg.hydra.runtime.choices
        lines = []
        for group in GROUPS.get(recipe, ()):
            chosen = choices.get(group)
            options = [chosen] if group == "student" else loader.get_group_options(group)
            marked = ", ".join(f"{o} (chosen)" if o == chosen else str(o) for o in options)
            lines.append(f"  {group}: {marked}")
    shown = OmegaConf.masked_copy(cfg, [str(k) for k in cfg if k != "hydra"])
    head = resume_help(recipe) if usage is None else usage
    return (head + "\n== Config groups (group=option) ==\n" + "\n".join(lines)
            + "\n\n== Config (override any key: key.sub=value) ==\n" + OmegaConf.to_yaml(shown)
            + "\nHydra's own flags: --hydra-help\n")


_FROM_CLI = False  # set by recipe_cli: a config error ends the command with one line, not a traceback




_OVERRIDE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)*)=(.*)$", re.S)


def _parse_override(override, recipe: str, where: str) -> tuple[str, str]:
    """``(key, value)`` of a ``key=value`` override the recipe's schema knows; anything else
    (``+``/``~`` additions and deletions, ``hydra.*`` keys such as callbacks, ``${...}``
    interpolations and resolvers, ``_target_``) raises ``SystemExit`` naming ``where``."""
    from torchrl_fmirl.training.config_schema import SCHEMAS, is_known_key

    if not isinstance(override, str):
        raise SystemExit(f"--resume: {where}: entry {override!r} is not a key=value string; refused")
    m = _OVERRIDE.match(override)
    if not m:
        raise SystemExit(f"--resume: {where}: override {override!r} refused: only plain key=value overrides of "
                         "known keys are replayed (no +/~ additions or deletions)")
    key, value = m.groups()
    if key.split(".")[0] == "hydra" or "_target_" in override or "${" in value:
        raise SystemExit(f"--resume: {where}: override {override!r} refused: hydra.* keys, _target_ and ${{...}} "
                         "interpolations are never replayed from a run directory (they can run code)")
    if recipe in SCHEMAS and not is_known_key(recipe, key):
        hint = ("; a discriminator kind of your own must be registered (register_discriminator_kind) in the "
                "process that resumes the run") if key.startswith("discriminator.") else ""
        raise SystemExit(f"--resume: {where}: override {override!r} refused: {key!r} is not a key of "
                         f"recipes/{recipe}.py's config schema{hint}")
    return key, value


_OPTION_NAME = re.compile(r"^[A-Za-z0-9_]+$")


def recipe_config_dir(script: str | None) -> Path | None:
    """The folder of the recipes' own Hydra configs: beside ``script`` when it is a recipe file of
    a checkout, else the installed ``torchrl_fmirl.recipes.config`` package's folder."""
    if script and script.endswith(".py") and (Path(script).parent / "config").is_dir():
        return Path(script).parent / "config"
    import importlib.util

    spec = importlib.util.find_spec("torchrl_fmirl.recipes.config")
    locations = list(spec.submodule_search_locations or []) if spec else []
    return Path(locations[0]) if locations else None


def check_group_choice(key: str, value: str, recipe: str, where: str, config_dirs: Sequence[Path]) -> None:
    """A recorded or repeated group choice (``task=...``) must name an option of the group: a
    plain name (no path separator, no ``..``) with a ``<group>/<name>.yaml`` in the recipes' configs
    or in the ``--config-dir`` named on this command line. A run directory is someone else's data:
    a choice such as ``task=../../runs/X/presets/evil`` would load a preset from it, and a preset
    can set ``hydra.*`` keys (callbacks) that run code."""
    from torchrl_fmirl.training.config_schema import GROUPS

    if key not in GROUPS.get(recipe, ()):
        return
    if not _OPTION_NAME.match(value):
        raise SystemExit(f"--resume: {where}: group choice {key}={value!r} refused: an option is a plain name "
                         "(letters, digits, _), never a path")
    if not any((d / key / f"{value}.yaml").is_file() for d in config_dirs):
        raise SystemExit(f"--resume: {where}: group choice {key}={value!r} refused: no {key}/{value}.yaml among the "
                         f"recipe's configs or the --config-dir named on this command line "
                         f"({', '.join(str(d) for d in config_dirs) or 'none found'})")


def _split_config_dir(args: Sequence[str]) -> tuple[str | None, list[str]]:
    """``(config_dir, others)``: Hydra's ``--config-dir DIR`` (also ``--config-dir=DIR``, ``-cd DIR``
    and the abbreviations argparse accepts, the last one winning as in argparse) taken out of
    ``args``; the other arguments in their order."""
    config_dir, others, i = None, [], 0
    while i < len(args):
        flag, eq, value = args[i].partition("=")
        if flag == "-cd" or (len(flag) > len("--config-") and "--config-dir".startswith(flag)):
            if not eq:
                if i + 1 >= len(args):
                    raise SystemExit(f"{args[i]} needs a directory")
                i, value = i + 1, args[i + 1]
            config_dir = value
        else:
            others.append(args[i])
        i += 1
    return config_dir, others


def recorded_config_dir(run_dir) -> str | None:
    """The ``--config-dir`` a run was started with: Hydra records its search path in the run's
    ``hydra/hydra.yaml`` (``hydra.runtime.config_sources``; ``--config-dir`` is the ``file`` source of
    provider ``command-line``, made absolute). Read as YAML data; only that path is taken from it.
    None when the run had none (or has no ``hydra/hydra.yaml``)."""
    import yaml

    path = Path(run_dir) / "hydra" / "hydra.yaml"
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SystemExit(  # noqa: B904  (the message carries the YAML error; no traceback is shown)
            f"--resume: {path}: not plain YAML data ({' '.join(str(err).split())[:200]}); refused")
    sources = data
    for key in ("hydra", "runtime", "config_sources"):
        sources = sources.get(key) if isinstance(sources, dict) else None
    if sources is None:
        return None
    if not isinstance(sources, list) or not all(isinstance(x, dict) for x in sources):
        raise SystemExit(f"--resume: {path}: hydra.runtime.config_sources is not a list of sources; refused")
    dirs = [x.get("path") for x in sources if x.get("provider") == "command-line"]
    if not dirs:
        return None
    if len(dirs) > 1 or not isinstance(dirs[0], str) or not os.path.isabs(dirs[0]) or any(
            x.get("schema") != "file" for x in sources if x.get("provider") == "command-line"):
        raise SystemExit(f"--resume: {path}: the recorded --config-dir {dirs!r} is not one absolute folder; refused")
    return dirs[0]


def rewrite_resume_flag(argv: Sequence[str], recipe: str | None = None) -> list[str]:
    """``--resume RUN_DIR`` → Hydra overrides that reuse the run's directory and config.

    - The run's ``hydra/overrides.yaml`` is read as YAML data (no tags) and each entry must be a
      plain ``key=value`` of a key in the recipe's schema (:mod:`config_schema`); the composed
      config is then validated by the recipe like any other. Nothing is instantiated from it.
    - Overrides given with ``--resume`` are applied if their key is ``--resume``-mutable
      (:func:`~torchrl_fmirl.training.recipe_configs.resume_mutable_keys`: the config fields flagged
      ``resume_mutable``; learning rates included: the optimizers take them over their loaded state), accepted
      if they repeat the run's value, and refused with a message otherwise. A group choice
      (``task=...``) must name an option of the recipes' configs or of the ``--config-dir`` named
      on this command line (:func:`check_group_choice`).
    - The run directory is locked (``.lock``) before Hydra writes in it, and refused if it holds a
      symbolic link (:func:`check_no_links`).
    - A run directory with a config (``hydra/overrides.yaml``) but no checkpoint yet (a run
      killed before its first one) restarts from scratch with that config.
    - ``--allow-empty-buffer`` (with ``--resume`` only): an off-policy recipe whose checkpoint's
      replay buffer is missing continues with an empty buffer (``TrainingRun(allow_empty_buffer=)``)
      instead of stopping with the error that names the folder.
    - ``--config-dir DIR`` (a folder of the user's own presets, e.g. ``DIR/task/my_task.yaml``): a
      run started with one (:func:`recorded_config_dir`, read as a path, never code) resumes only
      when this command names the same folder again (a preset can set ``hydra.*`` keys, which run
      code, and the run directory's record of it is someone else's data); it goes in front of the
      overrides, where Hydra's parser takes flags.

    Without ``--resume``, an explicit ``hydra.run.dir`` (also ``+``/``++hydra.run.dir``) is created
    and locked before Hydra writes in it, one that already holds a run is refused, and a
    ``--config-dir`` is moved in front of the overrides. ``recipe`` (``fmirl_ppo``, ...) names the
    schema the overrides are checked against; by default the stem of ``argv[0]`` (the script).
    """
    import yaml

    argv = list(argv)
    recipe = recipe or (Path(argv[0]).stem if argv else "")
    empty_buffer = "--allow-empty-buffer" in argv
    if empty_buffer:
        if "--resume" not in argv:
            raise SystemExit("--allow-empty-buffer only applies with --resume RUN_DIR (a fresh run starts with an "
                             "empty replay buffer anyway)")
        argv = [a for a in argv if a != "--allow-empty-buffer"]
    if "--resume" not in argv:
        fresh_dir = next((a.split("=", 1)[1] for a in argv[1:] if a.lstrip("+").startswith("hydra.run.dir=")), None)
        if fresh_dir:
            # locked before Hydra writes hydra/*.yaml into it: a second start into the same folder
            # is refused here, before it could rewrite the live run's recorded config
            try:
                claim_run_dir(fresh_dir, resuming=False, resume_with=f"--resume {fresh_dir}",
                              elsewhere="another hydra.run.dir")
            except RuntimeError as err:
                raise SystemExit(str(err)) from None
        config_dir, others = _split_config_dir(argv[1:])
        # Hydra's parser takes its flags before the overrides or after all of them, not in between
        return argv[:1] + (["--config-dir", config_dir] if config_dir is not None else []) + others
    i = argv.index("--resume")
    if i + 1 >= len(argv):
        raise SystemExit("--resume needs a run directory")
    run_dir = Path(argv[i + 1])
    if not holds_a_checkpoint(run_dir):
        # a run killed before its first checkpoint has its config but nothing to load: it
        # restarts from scratch (the same config and seed, so the same history); TrainingRun.resume
        # drops its CSV rows
        if not (run_dir / "hydra" / "overrides.yaml").is_file():
            raise SystemExit(f"--resume: no checkpoint.pt in {run_dir}, nor the config of a run that started there "
                             "(hydra/overrides.yaml): a run killed before it wrote its config left nothing to resume; "
                             "start it again with its original command")
    try:
        acquire_run_lock(run_dir)
    except RuntimeError as err:
        raise SystemExit(f"--resume: {err}") from None
    given_dir, rest = _split_config_dir(argv[1:i] + argv[i + 2:])
    rest = argv[:1] + rest
    config_dir = recorded_config_dir(run_dir)
    if given_dir is not None and (config_dir is None or os.path.realpath(given_dir) != os.path.realpath(config_dir)):
        raise SystemExit(
            f"--resume: --config-dir {given_dir} refused: the run was started "
            + (f"with --config-dir {config_dir} (hydra/hydra.yaml), and its presets are part of its config; resume "
               "without --config-dir (the recorded one is re-applied)" if config_dir else
               "without --config-dir (hydra/hydra.yaml); resume without it")
            + ", or start a new run")
    if config_dir is not None:
        if not os.path.isdir(config_dir):
            raise SystemExit(f"--resume: the run was started with --config-dir {config_dir} (hydra/hydra.yaml), which "
                             "is not a folder any more; put its presets back there to resume")
        if given_dir is None:
            inside = Path(os.path.realpath(config_dir)).is_relative_to(os.path.realpath(run_dir))
            raise SystemExit(
                f"--resume: the run was started with --config-dir {config_dir} (recorded in its hydra/hydra.yaml"
                + (", a folder inside the run directory, which came with it" if inside else "")
                + "); presets can set hydra.* keys, which run code, so a config dir is taken only when this command "
                f"names it: --resume {run_dir} --config-dir {config_dir}")
    choice_dirs = [d for d in (recipe_config_dir(argv[0]), Path(config_dir) if config_dir else None) if d is not None]
    saved = run_dir / "hydra" / "overrides.yaml"
    previous: list[str] = []
    if saved.exists():
        try:
            data = yaml.safe_load(saved.read_text())
        except yaml.YAMLError as err:
            raise SystemExit(  # noqa: B904  (the message carries the YAML error; no traceback is shown)
                f"--resume: {saved}: not plain YAML data ({' '.join(str(err).split())[:200]}); refused")
        if not isinstance(data, list):
            raise SystemExit(f"--resume: {saved}: expected a list of overrides, got {type(data).__name__}; refused")
        for o in data:
            if isinstance(o, str) and o.startswith("hydra.run.dir="):
                continue
            check_group_choice(*_parse_override(o, recipe, str(saved)), recipe, str(saved), choice_dirs)
            previous.append(o)
    saved_values = dict(o.split("=", 1) for o in previous)
    saved_cfg = None
    mutable = resume_mutable_keys()
    for o in rest[1:]:
        key, value = _parse_override(o, recipe, "the command line")
        check_group_choice(key, value, recipe, "the command line", choice_dirs)
        if key in mutable or saved_values.get(key) == value:
            continue
        if saved_cfg is None and (run_dir / "hydra" / "config.yaml").exists():
            saved_cfg = yaml.safe_load((run_dir / "hydra" / "config.yaml").read_text()) or {}
        current = saved_cfg
        for part in key.split("."):
            current = current.get(part, {}) if isinstance(current, dict) else None
        if current is not None and current != {} and yaml.safe_load(value or "null") == current:
            continue  # repeats the run's value
        raise SystemExit(
            f"--resume: override {o!r} refused: a resumed run takes {key} from its checkpoint and config, so it "
            f"would be recorded but not applied. Keys that can change on resume: {', '.join(mutable)}; "
            "start a new run for anything else")
    request_resume(run_dir, allow_empty_buffer=empty_buffer)
    flags = ["--config-dir", config_dir] if config_dir is not None else []
    return [argv[0], *flags, *previous, *rest[1:], f"hydra.run.dir={run_dir}"]


def from_cli() -> bool:
    """Whether this process runs a recipe's console command (:func:`recipe_cli`): a config error
    then ends it with one line, not a traceback."""
    return _FROM_CLI


def reproducing_command(script: str) -> str:
    """The command that reruns this process with its arguments: ``python <script> ...`` (the
    recipe's path in a checkout) when it was started as a script, the console command
    (``fmirl-ppo ...``) when it was started as one. For a job of a multirun (``-m``), the job's
    own overrides (Hydra's ``overrides.task``: ``task=hopper seed=1 ...``), not the sweep's."""
    launcher = Path(sys.argv[0]).name
    head = [launcher] if launcher.startswith("fmirl-") and not launcher.endswith(".py") else ["python", script]
    args = sys.argv[1:]
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        from hydra.types import RunMode

        hc = HydraConfig.get()
        if hc.mode == RunMode.MULTIRUN:
            args = list(hc.overrides.task)
    return " ".join([*head, *args])
