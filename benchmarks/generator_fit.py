"""How close the c = 1 generator's pairs are to the demonstrations after the teacher's pre-training.

The regularizer β‖π(s_G) − a_G‖² pulls the student towards the generated actions a_G; where the
generator is not yet fitted, those actions are off and the regularizer teaches them. For each
demonstration subset and number of pre-training steps (the recipe's ``pretrain_teacher`` with the
profile's discriminator), this prints, in the demonstrations' standardized state space:

- the demonstrations' own spread: each demonstration state's nearest state of *another* episode,
  and the action difference there (what "close" means for this data);
- the generated pairs: each generated state's nearest demonstration state, and the difference
  between the generated action and that demonstration's action.

With ``--expert KIND`` (an expert that acts on any state: pointmaze's ``planner``, the SAC experts) it also
asks the expert what it would do in each generated state: ``‖a_G − expert(s_G)‖`` says whether the
regularizer's target actions are right for their states (a joint generator can pair a state with
another situation's action); beside it the same for an action inpainted for s_G by the c = 1
field (:func:`conditional_actions`), a candidate for pairs whose a | s is right.

    python benchmarks/generator_fit.py                                   # pointmaze, 10 and 100 episodes
    python benchmarks/generator_fit.py --expert planner --pretrain-steps 1000
    python benchmarks/generator_fit.py --task hopper --episodes 25 --pretrain-steps 1000 4000 --expert sac

With ``--solvers`` it also compares ODE solvers on the same pre-trained field and the same noise
(a seeded draw): each ``SOLVER:STEPS``'s endpoints against a fine reference solve
(``--reference``, default ``euler:1000``), as the RMS distance in flow space (the standardized
joint the field lives in), beside the fit figures above and the time per ``--samples`` pairs. A
coarser or higher-order solver that lands as close to the reference as the profile's own (the fast
profile's ``euler:40``) samples the same distribution for the regularizer at less cost:

    python benchmarks/generator_fit.py --task hopper --episodes 4 --subsample 20 --pretrain-steps 2000 \
        --expert sac --solvers euler:40 euler:20 midpoint:10 midpoint:20
"""
from __future__ import annotations

import argparse
import time

import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_fmirl.data import load_demonstrations, subset_demonstrations
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.experts import make_expert
from torchrl_fmirl.modules.ode import integrate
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
    p.add_argument("--expert", default=None, metavar="KIND",
                   help="an expert of the task (pointmaze: planner; hopper, walker2d: sac) to score the generated "
                        "actions")
    p.add_argument("--subsample", type=int, default=None, help="then one transition in every K of each episode")
    p.add_argument("--solvers", nargs="*", default=[], metavar="SOLVER:STEPS",
                   help="ODE solvers to compare on the same noise, e.g. euler:40 midpoint:10")
    p.add_argument("--reference", default="euler:1000", metavar="SOLVER:STEPS",
                   help="the fine solve the --solvers are measured against")
    p.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                   help="recipe config overrides, e.g. discriminator.hidden_dim=512")
    return p.parse_args(argv)


def against_expert(expert, obs: torch.Tensor, act: torch.Tensor) -> tuple[float, float]:
    """Medians of ``‖act − expert(obs)‖`` and, for scale, of ``‖expert(obs)‖`` over the states of
    ``obs [N, D]``: the expert's deterministic action (a TensorDict policy reading ``"observation"``,
    or the pointmaze planner's ``act``, numpy in and out)."""
    if hasattr(expert, "act"):
        target = torch.as_tensor(expert.act(obs.double().numpy()), dtype=act.dtype)
    else:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            target = expert(TensorDict({"observation": obs}, batch_size=obs.shape[:1]))["action"].to(act.dtype)
    return float((act - target).norm(dim=-1).median()), float(target.norm(dim=-1).median())


def conditional_actions(disc, observation: torch.Tensor, steps: int) -> torch.Tensor:
    """Raw actions for the raw states ``observation [N, ds]`` from the teacher's c = 1 field by
    inpainting: the joint ODE from fresh noise whose state coordinates move with the constant
    velocity ``s − x₀ˢ`` (so Euler keeps them on the straight path to ``s``) while the action
    coordinates follow the field: an approximate sample of a | s, where :meth:`sample` draws s and
    a together."""
    s = disc.normalize_observation(observation)
    ds = s.shape[-1]
    x0 = torch.randn(s.shape[0], disc.input_dim)
    label = torch.ones(s.shape[0], dtype=torch.long)
    to_state = s - x0[:, :ds]
    with torch.no_grad():
        x1 = integrate(lambda x, t: torch.cat((to_state, disc.vector_field(x, t, label)[:, ds:]), -1), x0,
                       steps=steps)
    return disc.denormalize(x1)[1]


def solver_spec(text: str) -> tuple[str, int]:
    """``"midpoint:10"`` -> ``("midpoint", 10)``."""
    solver, _, steps = text.partition(":")
    if solver not in ("euler", "midpoint") or not steps.isdigit() or int(steps) < 1:
        raise SystemExit(f"--solvers/--reference: {text!r} is not SOLVER:STEPS with SOLVER euler or midpoint")
    return solver, int(steps)


def seeded_sample(disc, num: int, seed: int, solver: str, steps: int) -> tuple[TensorDict, torch.Tensor, float]:
    """``num`` c = 1 pairs of ``solver`` at ``steps`` from the noise of ``seed`` (the same for every
    solver), their flow-space joint and the solve's seconds."""
    t0 = time.perf_counter()
    with torch.no_grad():
        x = disc.sample(num, steps=steps, solver=solver, generator=torch.Generator().manual_seed(seed))
    seconds = time.perf_counter() - t0
    return x, torch.cat((x["observation"], x["action"]), -1), seconds


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="fmirl_ppo",
                      overrides=[f"task={args.task}", f"profile={args.profile}", *args.override])
    full = load_demonstrations(args.task).select("observation", "action", "episode")
    loc, scale = full["observation"].mean(0), full["observation"].std(0).clamp_min(1e-6)
    expert = make_expert(args.task, args.expert, make_env(args.task)) if args.expert else None
    rows = []
    for episodes in args.episodes:
        demos = subset_demonstrations(full, num_episodes=episodes, subsample=args.subsample)
        obs, act, ep = (demos["observation"] - loc) / scale, demos["action"], demos["episode"]
        dist = torch.cdist(obs, obs)
        dist[ep[:, None] == ep[None, :]] = float("inf")
        spread, nearest = dist.min(1)
        gap = (act - act[nearest]).norm(dim=-1).median()
        print(f"{args.task}, {episodes} episodes ({obs.shape[0]} transitions): a demonstration state's nearest state "
              f"of another episode: median {spread.median():.3f}, action difference there {gap:.3f}")
        if expert is not None:
            own, _ = against_expert(expert, demos["observation"], act)
            print(f"  the demonstrations' actions vs the {args.task} {args.expert} expert in their states: "
                  f"median {own:.3f}")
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
            if expert is not None:
                row["expert_action_difference_median"], norm = against_expert(
                    expert, generated["denormalized", "observation"], g_act)
                inpainted = conditional_actions(disc, generated["denormalized", "observation"], cfg.fm.steps)
                row["inpainted_expert_action_difference_median"], _ = against_expert(
                    expert, generated["denormalized", "observation"], inpainted)
                print(f"  {steps} pre-training steps: generated action vs the {args.expert} expert's in the generated "
                      f"state: median {row['expert_action_difference_median']:.3f} (the expert's action norm there: "
                      f"median {norm:.3f}); an action inpainted for that state instead: median "
                      f"{row['inpainted_expert_action_difference_median']:.3f}", flush=True)
            if args.solvers:
                row["solvers"] = compare_solvers(disc, args, loc, scale, obs, act, expert)
            rows.append(row)
            print(f"  {steps} pre-training steps: FM loss {fm_loss:.3f} | generated state -> nearest demonstration "
                  f"state: median {row['state_distance_median']:.3f} (90 % {row['state_distance_p90']:.3f}) | "
                  f"generated action vs that demonstration's: median {row['action_difference_median']:.3f}", flush=True)
    return rows


def compare_solvers(disc, args, loc, scale, obs, act, expert) -> dict:
    """Each of ``args.solvers`` on the same noise: its endpoints' RMS distance to the reference
    solve's, its seconds per ``args.samples`` pairs, and the fit figures of :func:`main`."""
    _, reference, _ = seeded_sample(disc, args.samples, args.seed, *solver_spec(args.reference))
    out = {}
    for text in args.solvers:
        solver, steps = solver_spec(text)
        g, joint, seconds = seeded_sample(disc, args.samples, args.seed, solver, steps)
        rms = float((joint - reference).pow(2).mean().sqrt())  # per coordinate, flow space
        g_obs = (g["denormalized", "observation"] - loc) / scale
        d, i = torch.cdist(g_obs, obs).min(1)
        res = {"evaluations": steps * (2 if solver == "midpoint" else 1), "endpoint_rms_vs_reference": rms,
               "seconds": seconds, "state_distance_median": float(d.median()),
               "action_difference_median": float((g["denormalized", "action"] - act[i]).norm(dim=-1).median())}
        extra = ""
        if expert is not None:
            res["expert_action_difference_median"], _ = against_expert(
                expert, g["denormalized", "observation"], g["denormalized", "action"])
            extra = f" | vs the expert's action {res['expert_action_difference_median']:.3f}"
        out[text] = res
        print(f"    {text:>12} ({res['evaluations']:>3} field evaluations, {seconds:.3f} s): endpoints vs "
              f"{args.reference}: RMS {rms:.4f} | nearest demonstration state {res['state_distance_median']:.3f}, "
              f"action difference {res['action_difference_median']:.3f}{extra}", flush=True)
    return out


if __name__ == "__main__":
    main()
