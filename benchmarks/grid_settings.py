"""What a run's settings are, for ``benchmarks/learning.py aggregate`` and benchmarks/report.py:
the settings fingerprint of a composed recipe config (:func:`settings_fingerprint`: seed, logging,
checkpointing, device and speed switches left out, :data:`NOT_SETTINGS`; keys added since runs
were recorded left out at the value that did what their absence did, :data:`NEUTRAL_ADDITIONS`),
the env a run recorded against the one the code builds now (:func:`with_env_entries`), the
config a grid cell composes by default (:func:`default_config`, :func:`default_fingerprint`), a
run command's overrides of it (:func:`settings_overrides`), its data regime (:func:`run_protocol`)
and, from those, the entry the learning table shows per task and method (:func:`pick_for_table`).

Not a script: benchmarks/learning.py (the command line) and benchmarks/report.py import it by
name, with benchmarks/ on ``sys.path``."""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import shlex
import sys
from pathlib import Path

from grid_run import METHODS, ROOT, budget_overrides

# config paths that do not change what a run learns: where it runs, how fast, what it logs; and
# task.demo_episodes, task.demo_subsample, task.fast and task.paper_protocol, defaults of demos.num_episodes,
# demos.subsample, the fast profile's reward offset and clip and protocol=paper's demos, whose own keys
# hold the values used
NOT_SETTINGS = ("seed", "resume", "device", "compile", "threads", "logger", "checkpoint", "hydra", "speed", "export",
                "collector.backend", "collector.num_workers", "task.demo_episodes", "task.demo_subsample",
                "task.fast", "task.paper_protocol")

# keys added after runs were recorded, with the value that does what a config without them did:
# left out of the fingerprint at that value, so runs from before and after the key pool
NEUTRAL_ADDITIONS = {"demos.subsample": None, "demos.subsample_seed": 0, "demos.fraction": None,
                     "demos.fraction_seed": 0, "protocol": "ours", "network.time_embedding": "sinusoidal",
                     "fm.pool_refresh": 1.0}
# keys that act only where another is set (the subset's seed without a subset): left out while it is null
ACTS_ONLY_WITH = {"demos.subsample_seed": "demos.subsample", "demos.fraction_seed": "demos.fraction"}


# discriminator keys of the flat section older runs recorded, under their per-kind names
LEGACY_DISCRIMINATOR_KEYS = {"mlp_hidden_sizes": "hidden_sizes", "airl_state_only": "state_only",
                             "airl_shaping_hidden_sizes": "shaping_hidden_sizes", "vail_latent_dim": "latent_dim",
                             "vail_information_constraint": "information_constraint", "vail_beta_lr": "beta_lr",
                             "vail_beta_init": "beta_init"}


def canonical_settings(cfg: dict) -> dict:
    """``cfg`` as the settings that act on the run, the same for a config written before and after
    the per-kind ``discriminator`` sections: that section holds its kind's keys only (the flat
    section's keys of other kinds, which that kind never read, are left out; missing ones take
    the kind's defaults), and the SAC recipe's config has no ``ppo`` section (it was unused)."""
    from torchrl_fmirl.training import DISCRIMINATOR_CONFIGS
    from torchrl_fmirl.training.components import discriminator_section

    cfg = dict(cfg)
    section = cfg.get("discriminator")
    if isinstance(section, dict) and section.get("kind", "fm") in DISCRIMINATOR_CONFIGS:
        own = {f.name for f in dataclasses.fields(DISCRIMINATOR_CONFIGS[section.get("kind", "fm")])}
        renamed = {LEGACY_DISCRIMINATOR_KEYS.get(k, k): v for k, v in section.items()}
        cfg["discriminator"] = discriminator_section({"discriminator": {k: v for k, v in renamed.items() if k in own}})
    if "sac" in cfg:
        cfg.pop("ppo", None)
    return cfg


def settings_fingerprint(raw: dict) -> str:
    """The fingerprint of a composed, unresolved recipe config (as Hydra writes it to
    ``hydra/config.yaml``): interpolations resolved where they can be, :func:`canonical_settings`,
    :data:`NOT_SETTINGS` left out, hashed."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    raw = dict(raw)
    raw.pop("hydra", None)
    try:  # e.g. demos.num_episodes: ${oc.select:task.demo_episodes,null} -> its value
        cfg = OmegaConf.to_container(OmegaConf.create(raw), resolve=True)
    except OmegaConfBaseException:  # a recipe's own resolver (fm_policy_rl's `lower`): as written
        cfg = raw
    cfg = canonical_settings(cfg)

    def lookup(dotted: str):
        node = cfg
        for part in dotted.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        return node

    demos = cfg.get("demos")
    if isinstance(demos, dict) and demos.get("fraction_seed") is not None and demos["fraction_seed"] == cfg.get("seed"):
        demos["fraction_seed"] = "run seed"  # protocol=paper draws each seed's share with its own seed: one setting
    inert = [k for k, needs in ACTS_ONLY_WITH.items() if lookup(needs) is None]
    for dotted in (*NOT_SETTINGS, *NEUTRAL_ADDITIONS, *inert):
        parent, _, leaf = dotted.rpartition(".")
        node = lookup(parent) if parent else cfg
        if isinstance(node, dict) and leaf in node:
            if dotted in NOT_SETTINGS or dotted in inert or node[leaf] == NEUTRAL_ADDITIONS[dotted]:
                node.pop(leaf)
    return hashlib.sha1(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:8]


def run_config(run_dir: Path) -> dict | None:
    """The run's composed config as Hydra wrote it (``hydra/config.yaml``; ``None`` without one)."""
    import yaml

    path = run_dir / "hydra" / "config.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else None


def run_settings(run_dir: Path) -> str | None:
    """A short fingerprint of the run's composed config (``hydra/config.yaml``,
    :func:`settings_fingerprint`): two runs with the same fingerprint differ only in seed and
    plumbing, so their scores may be pooled. ``None`` when the run directory has no config."""
    cfg = run_config(run_dir)
    return None if cfg is None else settings_fingerprint(cfg)


def current_env(task: str, knobs: dict) -> dict | None:
    """The env record (``summary.env``: gym id, knobs, builder settings) that a run of ``task``
    with ``knobs`` would write with the code as it is now; ``None`` for a task it no longer builds."""
    from omegaconf import OmegaConf

    from torchrl_fmirl.training.task import run_env_settings

    try:
        return run_env_settings(OmegaConf.create({"task": {"name": task}, "env": {"knobs": knobs}}))
    except Exception:  # noqa: BLE001  (a task, gym id or knob this code no longer builds)
        return None


def with_env_entries(runs: list[dict]) -> list[dict]:
    """``runs`` with the settings of each run built with another env than the code builds now for
    its knobs (``env_record_changes`` of its recorded ``env``) suffixed ``+env<digest of that env>`` and
    its ``env_changes`` set, so that :func:`grid_records.group_runs` keeps such runs apart: the config holds only
    the knobs given, so a changed builder default leaves the fingerprint as it was. Runs without
    a record are taken to be of the current env. Recomputed at every aggregate from the runs'
    records (stored in results.json too), so a later change of a default separates runs that
    were pooled before it."""
    from torchrl_fmirl.training.task import env_record_changes

    knobs: dict[tuple, dict] = {}
    for r in runs:  # an entry's runs share their knobs: the config (and so the fingerprint) holds them
        if r.get("env"):
            knobs.setdefault((r["task"], r["settings"]), r["env"].get("knobs") or {})
    now = {key: current_env(key[0], k) for key, k in knobs.items()}
    out = []
    for r in runs:
        changes = env_record_changes(r.get("env"), now.get((r["task"], r["settings"])))
        if changes:
            digest = hashlib.sha1(json.dumps(r["env"], sort_keys=True).encode()).hexdigest()[:6]
            r = {**r, "settings": f"{r['settings']}+env{digest}", "env_changes": changes}
        out.append(r)
    return out


def base_settings(settings: str | None) -> str | None:
    """A recorded entry's settings fingerprint without the env suffix of :func:`with_env_entries`
    (which every aggregate recomputes)."""
    return settings.split("+env")[0] if settings else settings


@functools.cache
def _default_config(task: str, method: str, budget: str, extras: tuple[str, ...] = ()) -> str:
    """The config a grid cell of (task, method, budget) composes with ``--extra extras`` (none: the
    cell's default), as JSON (unresolved, like ``hydra/config.yaml``), and its config-group
    choices under ``"__choices__"``; cached: composing takes a fraction of a second."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import torchrl_fmirl.training  # noqa: F401  (registers the discriminator config groups the recipes use)

    m = METHODS[method]
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose(Path(m.recipe).stem, overrides=[*m.overrides, f"task={task}", *budget_overrides(m, budget),
                                                      *extras], return_hydra_config=True)
    choices = OmegaConf.to_container(cfg.hydra.runtime.choices, resolve=False)
    raw = OmegaConf.to_container(cfg, resolve=False)
    raw.pop("hydra", None)
    return json.dumps({**raw, "__choices__": choices})


_DEFAULT_FAILURES: set[tuple[str, str, str, tuple[str, ...]]] = set()


def default_config(task: str, method: str, budget: str, extras: tuple[str, ...] = ()) -> dict | None:
    """:func:`_default_config` as a dict; ``None`` (with a warning, once) when the current recipes
    cannot compose it, e.g. a task or budget recorded by an older grid."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        return json.loads(_default_config(task, method, budget, tuple(extras)))
    except (HydraException, OmegaConfBaseException, ValueError) as err:
        if (task, method, budget, tuple(extras)) not in _DEFAULT_FAILURES:
            _DEFAULT_FAILURES.add((task, method, budget, tuple(extras)))
            print(f"warning: no default config for {task}/{method}/{budget}"
                  + (f" with {' '.join(extras)}" if extras else "") + f": {type(err).__name__}: {err}",
                  file=sys.stderr)
        return None


def default_fingerprint(task: str, method: str, budget: str, extras: tuple[str, ...] = ()) -> str | None:
    """:func:`settings_fingerprint` of :func:`default_config` (``None`` where that is): with
    ``extras``, the fingerprint the runs of that cell with ``--extra extras`` record."""
    cfg = default_config(task, method, budget, extras)
    if cfg is None:
        return None
    cfg.pop("__choices__")
    return settings_fingerprint(cfg)


# overrides that change how a run is measured, not what it learns: a run that only sets these is
# still a run of the default settings for the table (its fingerprint differs, so it is not pooled)
MEASUREMENT_KEYS = ("eval.interval_frames", "eval.interval_steps", "eval.episodes", "eval.final_episodes",
                    "eval.num_envs")


def command_tokens(command: str) -> list[str]:
    """A recorded recipe command as its words (split on blanks where it was recorded unquoted, an
    apostrophe in a value making it unparseable by a shell's rules)."""
    try:
        return shlex.split(command)
    except ValueError:
        return command.split()


def settings_overrides(task: str, method: str, budget: str, command: str | None) -> list[str] | None:
    """The overrides of a run's ``command`` that set something other than the current default
    of its grid cell (:func:`default_config`), parsed with Hydra's override grammar: the grid's
    own ``task``/``seed``/budget/``hydra`` overrides, the method's fixed ones,
    :data:`NOT_SETTINGS`, :data:`MEASUREMENT_KEYS` and overrides that restate a default (a value,
    or a config group's default option) are left out; a deletion or an override that does not
    parse counts. ``None`` when this cannot be told (no command, or no default config)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    cfg = default_config(task, method, budget)
    if not command or cfg is None:
        return None
    choices = cfg.pop("__choices__")
    m = METHODS[method]
    own = {o.split("=", 1)[0] for o in (*m.overrides, *budget_overrides(m, budget))} | {"task", "seed"}
    resolved = OmegaConf.create(cfg)
    tokens = command_tokens(command)
    script = next((i for i, t in enumerate(tokens) if t.endswith(".py")), 0)
    parser = OverridesParser.create()
    def ignored(key: str) -> bool:
        return (key in own or key == "hydra" or key.startswith(("hydra.", "hydra/")) or key in MEASUREMENT_KEYS
                or any(key == k or key.startswith(k + ".") for k in NOT_SETTINGS))

    extra = []
    for token in tokens[script + 1:]:
        if token.startswith("-") or ignored(token.split("=", 1)[0].lstrip("+~").split("@", 1)[0]):
            continue
        try:
            override = parser.parse_overrides([token])[0]
        except HydraException:
            extra.append(token)
            continue
        key = override.key_or_group
        if override.is_delete():
            extra.append(token)
            continue
        value = override.value()
        group = f"{key}@{override.package}" if override.package else key
        if group in choices:
            same = choices[group] == value
        else:
            try:
                current = OmegaConf.select(resolved, key, default=KeyError)
                if OmegaConf.is_config(current):
                    current = OmegaConf.to_container(current, resolve=True)
                same = current is not KeyError and current == value
            except OmegaConfBaseException:
                same = False
        if not same:
            extra.append(token)
    return extra


def command_protocol(commands) -> str:
    """``paper`` when a recipe command (a string, or a list of them) sets ``protocol=paper``, else
    ``ours`` (the default, and what every run recorded before the ``protocol`` group was)."""
    for command in [commands] if isinstance(commands, str) else commands or []:
        if any(t.lstrip("+") == "protocol=paper" for t in command_tokens(command or "")):
            return "paper"
    return "ours"


def run_protocol(run_dir: Path, command: str | None) -> str:
    """The run's data regime: its composed config's ``protocol`` (``hydra/config.yaml``), or, for a
    run without one, :func:`command_protocol` of its command."""
    cfg = run_config(run_dir) or {}
    if isinstance(cfg, dict) and cfg.get("protocol") in ("ours", "paper"):
        return cfg["protocol"]
    return command_protocol(command)


def pick_for_table(groups) -> dict[tuple[str, str], tuple[str, list[dict]]]:
    """Per (task, method), the entry shown in the table: first one whose settings are the
    current defaults of its grid cell (its fingerprint equals :func:`default_config`'s), then the
    one with the fewest overrides of those defaults (:func:`settings_overrides`; measurement-only
    overrides such as ``eval.final_episodes`` do not count), then the newest (latest run date),
    the largest budget (frames, then BC steps), the most seeds, and last the settings
    fingerprint, so that the pick never depends on the order of ``groups``. Other entries stay in
    results.json and in the list under the table, labelled."""
    def rank(key: tuple, runs: list[dict]) -> tuple:
        task, method, budget, settings = key
        is_default = settings is not None and settings == default_fingerprint(task, method, budget)
        extra = settings_overrides(task, method, budget, runs[0].get("command"))
        return (is_default, not runs[0].get("env_changes"), -(len(extra) if extra is not None else 1_000),
                max(r["run_date"] or "" for r in runs),
                runs[0]["frames"] or 0, runs[0]["train_steps"] or 0, len(runs), str(settings))

    best: dict[tuple[str, str], tuple[str, list[dict]]] = {}
    ranks: dict[tuple[str, str], tuple] = {}
    for key, runs in groups.items():
        task, method, budget, _ = key
        r = rank(key, runs)
        if (task, method) not in best or r > ranks[(task, method)]:
            best[(task, method)], ranks[(task, method)] = (budget, runs), r
    return best
