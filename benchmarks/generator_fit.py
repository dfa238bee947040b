"""How close the c = 1 generator's pairs are to the demonstrations after the teacher's pre-training.

The regularizer β‖π(s_G) − a_G‖² pulls the student towards the generated actions a_G; where the
generator is not yet fitted, those actions are off and the regularizer teaches them. For each
demonstration subset and number of pre-training steps (the recipe's ``pretrain_teacher`` with the
profile's discriminator), this prints, in the demonstrations' standardized state space:

- the demonstrations' own spread: each demonstration state's nearest state of *another* episode,
  and the action difference there (what "close" means for this data);
- the generated pairs: each generated state's nearest demonstration state, and the difference
  between the generated action and that demonstration's action.

    python benchmarks/generator_fit.py                                   # pointmaze, 10 and 100 episodes
    python benchmarks/generator_fit.py --task hopper --episodes 25 --pretrain-steps 1000 4000
"""
from __future__ import annotations

import argparse

import torch
from hydra import compose, initialize_config_dir

from torchrl_fmirl.data import load_demonstrations, subset_demonstrations
from torchrl_fmirl.training.components import components_from_config
from torchrl_fmirl.training.steps import pretrain_teacher

try:
    from torchrl_fmirl.recipes import config as _recipe_config  # installed: the packaged configs
    CONFIG_DIR = _recipe_config.__path__[0]
except ImportError:  # pragma: no cover - a checkout without the package installed
    from pathlib import Path

    CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "recipes" / "config")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="pointmaze")
    p.add_argument("--profile", default="fast")
    p.add_argument("--episodes", type=int, nargs="+", default=[10, 100], help="first-N demonstration episodes")
    p.add_argument("--pretrain-steps", type=int, nargs="+", default=[1000, 4000])
    p.add_argument("--samples", type=int, default=4096, help="generated pairs per measurement")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="fmirl_ppo", overrides=[f"task={args.task}", f"profile={args.profile}"])
    full = load_demonstrations(args.task).select("observation", "action", "episode")
    loc, scale = full["observation"].mean(0), full["observation"].std(0).clamp_min(1e-6)
    rows = []
    for episodes in args.episodes:
        demos = subset_demonstrations(full, num_episodes=episodes)
        obs, act, ep = (demos["observation"] - loc) / scale, demos["action"], demos["episode"]
        dist = torch.cdist(obs, obs)
        dist[ep[:, None] == ep[None, :]] = float("inf")
        spread, nearest = dist.min(1)
        gap = (act - act[nearest]).norm(dim=-1).median()
        print(f"{args.task}, {episodes} episodes ({obs.shape[0]} transitions): a demonstration state's nearest state "
              f"of another episode: median {spread.median():.3f}, action difference there {gap:.3f}")
        for steps in args.pretrain_steps:
            torch.manual_seed(args.seed)
            disc = components_from_config(cfg, obs.shape[-1], act.shape[-1]).discriminator
            disc.fit_normalization(demos["observation"], demos["action"])
            d_cfg = cfg.discriminator
            opt = torch.optim.Adam(disc.parameters(), lr=d_cfg.lr, betas=tuple(d_cfg.adam_betas))
            fm_loss = pretrain_teacher(disc, opt, demos, steps, d_cfg.pretrain_batch_size)
            with torch.no_grad():
                generated = disc.sample(args.samples, steps=cfg.fm.steps, solver=cfg.fm.solver)
            g_obs = (generated["denormalized", "observation"] - loc) / scale
            g_act = generated["denormalized", "action"]
            d, i = torch.cdist(g_obs, obs).min(1)
            row = {"episodes": episodes, "pretrain_steps": steps, "fm_loss": fm_loss,
                   "state_distance_median": float(d.median()), "state_distance_p90": float(d.quantile(0.9)),
                   "action_difference_median": float((g_act - act[i]).norm(dim=-1).median())}
            rows.append(row)
            print(f"  {steps} pre-training steps: FM loss {fm_loss:.3f} | generated state -> nearest demonstration "
                  f"state: median {row['state_distance_median']:.3f} (90 % {row['state_distance_p90']:.3f}) | "
                  f"generated action vs that demonstration's: median {row['action_difference_median']:.3f}", flush=True)
    return rows


if __name__ == "__main__":
    main()
