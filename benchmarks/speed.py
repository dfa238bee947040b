"""Speed benchmarks of torchrl_fmirl, each a ratio measured side by side in one run (median of
--repeats interleaved repetitions). The last printed line is one JSON object.

    python benchmarks/speed.py            # full (~20 minutes on 2 cores)
    python benchmarks/speed.py --quick    # fewer frames, 1 repetition (~6 minutes; the peer venv is cached)

1. Peer comparison at imitation's published Hopper GAIL settings (8 envs, 4,096-frame rollouts,
   20 epochs of 512-row minibatches, 64x64 networks, 1 torch thread), the same number of frames
   (49,152; quick 16,384), run one after the other in each repetition:
   - imitation 1.0.1's GAIL (stable-baselines3 PPO) in a virtualenv of its own (its gymnasium 0.29
     pin conflicts with ours), created on first use under --peer-venv (default
     ~/.cache/torchrl_fmirl/peer_venv) and reused after; our shipped Hopper demonstrations as its
     Transitions; the settings are printed;
   - this project's ``method=gail`` and ``method=fmirl`` (fast profile) recipes with
     ``collector.frames_per_batch=4096 ppo.epochs=20 ppo.num_minibatches=8 'ppo.hidden_sizes=[64,64]'``,
     8 envs, their ``speed`` defaults.
   ``gail_vs_imitation_ratio`` and ``fmirl_vs_imitation_ratio``: frames/s ÷ imitation's frames/s
   (each over its whole training loop: collection and updates, no evaluation), the median over the
   repetitions of each repetition's ratio; the details' ``*_cpu`` ratios divide each frames/s by
   the share of a core its process got (CPU time ÷ wall time), which other load disturbs less.
2. The authors' PPO settings (Hopper-v5, 8 envs, 2,048-frame batches, 10 epochs × 32 minibatches,
   256×256 networks; 32,768 frames, quick 10,240): the FM-IRL recipe (fast profile) and plain
   torchrl PPO (true reward, no discriminator, the recipe's env pipeline and PPO loss), both with the
   same speed features (lean env and collector policy, fused PPO, fused Adam, flush-denormal, the
   compiled PPO loss a 1M-frame run has), in steady state (the first batch, with the compile and
   warm-up, left out of both):
   - ``overhead_ratio``: FM-IRL frames/s ÷ plain PPO frames/s;
   - ``fm_work_vs_ppo_update``: (FM-IRL's training time per batch − plain PPO's) ÷ plain PPO's, i.e.
     FM-IRL's own work per batch (teacher updates, reward, generator pool, the regularizer's share
     of the PPO epochs) in units of the PPO update it rides on;
   - ``collection_efficiency``: the recipe's collector frames/s (8 envs, the real student) ÷ raw
     gymnasium Hopper-v5 steps/s (one env, random actions, no torch);
   - ``minutes_per_million_frames``: 1e6 ÷ the recipe's frames/s, in minutes; the details add
     ``minutes_per_million_frames_idle_estimate``, that × the share of a core the recipe process got
     (its CPU time ÷ wall time, one torch thread), i.e. about what an idle machine would show.
3. ``sac_update_ms``: one SAC update (batch 256, 256×256 networks, 1 thread), from
   ``benchmarks/sac_update.py --compile`` (its last JSON line); ``sac_update_vs_floor``: the compiled
   update (``train_expert.py``'s default) ÷ 16 of the ``256 × 256 × 256`` matmuls it times in the
   same run (the update's dense work).
   ``fp_step_vs_floor`` (section ``bc``): one FP training step as ``recipes/bc.py`` runs it (batch 256,
   the 4 × 256 field, compiled) ÷ the matmuls of that field's forward and backward at the same
   shapes, timed in the same run (``benchmarks/bc_step.py``; DP's beside it).
4. ``reward_speedup_at_equal_std``: S = 100 on a 4096 batch of 14-dim transitions, a trained field
   with agent ≈ expert (the regime of adversarial training once the student imitates):
   throughput and logit std of the common-random-numbers estimator vs the naive independent
   estimator; the speed-up is reported at the naive estimator's std (the naive S needed to
   match the CRN std, by std ∝ 1/√S).
5. ``student_vs_fp_latency_ratio``: batch-1 CPU latency of the deployed student (2×256 MLP) ÷ the
   FP baseline actor (torchrl_fmirl.baselines.FlowMatchingBCPolicy, 100 Euler steps).

3c. ``robotics_collection_efficiency`` (section ``robotics``): for Fetch-pick, Hand-rotate and
   Ant-goal, the recipe's collector frames/s (8 lean envs, the student's Gaussian) ÷ raw MuJoCo env
   steps/s of the same envs in the same run (the time inside their ``mujoco.mj_step`` calls alone),
   i.e. the share of collection that is physics; the smallest of the three.
6. ``--grid-costs`` (alone): the protocol grid's cost table, minutes per 1M frames of each task's
   FM-IRL, DRAIL and GAIL cell (``protocol=paper``, the task preset; a few timed batches after a
   first left out, no evaluation) and FP minutes per 15,000 steps, one cell after another in one
   run; ``details.grid_costs`` holds the rows.

``--plain`` runs this project's side with every ``speed`` switch off; ``--recipe-root DIR`` runs the
recipes of another checkout (e.g. a worktree of an older commit, without ``speed`` keys: pass
``--plain`` too) for before/after measurements on the same machine; ``--sections`` picks parts.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("peer", "authors", "sac", "bc", "robotics", "reward", "latency")
DEFAULT_PEER_VENV = Path.home() / ".cache" / "torchrl_fmirl" / "peer_venv"

#: imitation's benchmarking/example_gail_seals_hopper_best_hp_eval.json (imitation 1.0.x)
IMITATION_GAIL_HOPPER = {
    # seals/Hopper-v1 (the published env) observes 12 numbers (x position included); our Hopper
    # demonstrations have gymnasium's 11, so gymnasium's Hopper-v4 (mujoco, 1,000-step limit, falls
    # end episodes as in our Hopper-v5: allow_variable_horizon)
    "env": "Hopper-v4", "n_envs": 8, "rollout_frames": 4096, "allow_variable_horizon": True,
    "algorithm_kwargs": {"demo_batch_size": 128, "gen_replay_buffer_capacity": 4096, "n_disc_updates_per_round": 8},
    "reward_net": "BasicRewardNet(normalize_input_layer=RunningNorm) + NormalizedRewardNet(RunningNorm)",
    "ppo": {"n_steps": 512, "batch_size": 512, "clip_range": 0.1, "ent_coef": 0.001255299425412744,
            "gae_lambda": 0.98, "gamma": 0.995, "learning_rate": 4.3984856156897565e-5, "max_grad_norm": 0.9,
            "n_epochs": 20, "vf_coef": 0.20315938606555833},
    "policy": "MlpPolicy, ReLU, NormalizeFeaturesExtractor(RunningNorm), net_arch pi [64, 64], vf [64, 64]",
    "torch_threads": 1,
}
#: this project's recipes at imitation's PPO settings (the command line of the comparison)
OUR_PEER_SETTINGS = ["collector.frames_per_batch=4096", "ppo.epochs=20", "ppo.num_minibatches=8",
                     "ppo.hidden_sizes=[64,64]", "env.num_envs=8"]
#: the authors' PPO settings on Hopper (the recipe's hopper task with the fast profile)
AUTHORS_SETTINGS = {"frames_per_batch": 2048, "num_envs": 8, "epochs": 10, "minibatches": 32, "hidden": (256, 256)}
SPEED_OFF = ["speed.env_backend=serial", "speed.lean_policy=false", "speed.fused_ppo=false", "speed.fused_adam=false",
             "speed.flush_denormal=false", "speed.compile_ppo=false"]


def raw_gym_steps_per_s(steps: int) -> float:
    import gymnasium as gym

    env = gym.make("Hopper-v5")
    env.reset(seed=0)
    space = env.action_space
    actions = np.random.default_rng(0).uniform(space.low, space.high, size=(steps, space.shape[0])).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def steady(rows: list[dict], skip_first: bool) -> dict:
    """frames/s and collector frames/s of a recipe's history rows (``time/iteration_s`` is an
    iteration's training time, the rest of the elapsed time is collection); ``skip_first`` leaves
    the first batch out (the compile and warm-up)."""
    if skip_first and len(rows) < 2:
        raise ValueError("steady(skip_first=True) needs at least two batches")
    t0, f0 = (rows[0]["time/elapsed_s"], rows[0]["frames"]) if skip_first else (0.0, 0)
    used = rows[1:] if skip_first else rows
    total_s = rows[-1]["time/elapsed_s"] - t0
    train_s = sum(r["time/iteration_s"] for r in used)
    n = rows[-1]["frames"] - f0
    out = {"fps": n / total_s, "collect_fps": n / max(1e-9, total_s - train_s),
           "train_s_per_batch": train_s / len(used)}
    if "cpu_share" in rows[-1]:
        out["cpu_share"] = rows[-1]["cpu_share"]
    return out


# ---------------------------------------------------------------------------------------------- plain PPO
def plain_ppo_fps(frames: int, *, speed: bool, compile: bool) -> dict:
    """Plain torchrl PPO on Hopper-v5 with the true reward at the authors' settings, through the
    recipe's env pipeline (TaskEnvFactory: ObservationNorm, action clipping; the lean env and lean
    collector policy with ``speed``) and its PPO loss (FMRegularizedPPOLoss with β = 0, i.e. ClipPPOLoss, through
    ``ppo_epochs``: fused, fused Adam and compiled per ``speed``/``compile``), GAE, no discriminator."""
    import torch
    from torchrl.objectives.value import GAE

    from torchrl_fmirl import FMRegularizedPPOLoss, make_student
    from torchrl_fmirl.training.collection import LeanGaussianPolicy
    from torchrl_fmirl.training.collectors import make_collector
    from torchrl_fmirl.training.ppo_update import FusedPPOUpdate, ppo_epochs, use_fused_adam
    from torchrl_fmirl.training.run import guarded_total_loss
    from torchrl_fmirl.training.task import (
        NORM_KEY,
        TaskEnvFactory,
    )

    s = AUTHORS_SETTINGS
    factory = TaskEnvFactory("hopper", {}, s["num_envs"], 0, torch.zeros(11), torch.ones(11),
                             "lean" if speed else "serial")
    actor, critic = make_student(11, 3, hidden_sizes=s["hidden"], observation_key=NORM_KEY)
    loss = FMRegularizedPPOLoss(actor, critic, fm_coeff=0.0, clip_epsilon=0.2, entropy_coeff=1e-3, critic_coeff=0.5,
                                normalize_advantage=True, loss_critic_type="l2")
    loss.set_keys(observation=NORM_KEY)
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-4)
    total = lambda out, what: guarded_total_loss(out, what, 0, lambda: None)  # noqa: E731
    fused = None
    torch.set_flush_denormal(speed)
    if speed:
        use_fused_adam(opt)
        fused = FusedPPOUpdate(loss, opt, max_grad_norm=0.5, total_loss=total, compile=compile)
    policy = LeanGaussianPolicy(actor) if speed else actor
    collector = make_collector(factory, policy, frames_per_batch=s["frames_per_batch"], total_frames=frames)
    rows, n, t_start, cpu0 = [], 0, time.perf_counter(), time.process_time()
    for batch in collector:
        t_iter = time.perf_counter()
        n += batch.numel()
        with torch.no_grad():
            gae(batch)
        ppo_epochs(loss, opt, batch.reshape(-1), epochs=s["epochs"],
                   minibatch=s["frames_per_batch"] // s["minibatches"],
                   max_grad_norm=0.5, total_loss=total, fused=fused)
        now = time.perf_counter()
        rows.append({"frames": n, "time/iteration_s": now - t_iter, "time/elapsed_s": now - t_start})
    collector.shutdown()
    torch.set_flush_denormal(False)  # process-wide: the later sections run as before
    out = steady(rows, skip_first=True)
    out["cpu_share"] = min(1.0, (time.process_time() - cpu0) / (time.perf_counter() - t_start))
    return out


# ---------------------------------------------------------------------------------------------- recipes
def hopper_demos(tmp: Path) -> str:
    """The shipped hopper set if there is one, else a small random-policy set (speed only)."""
    from torchrl_fmirl.data import available_demonstrations, save_demonstrations
    from torchrl_fmirl.data.collect import collect_episodes
    from torchrl_fmirl.envs import make_env

    if "hopper" in available_demonstrations():
        return "hopper"
    path = tmp / "hopper_random"
    save_demonstrations(collect_episodes(make_env("hopper", seed=0), None, 20, max_steps=200), path,
                        {"task": "hopper", "expert": "random", "command": "benchmarks/speed.py"})
    return str(path)


def run_recipe(overrides: list[str], run_dir: Path, recipe_root: Path, task: str = "hopper") -> list[dict]:
    """recipes/fmirl_ppo.py of ``recipe_root`` (its own package first on the path) on ``task``, no
    evaluation inside the timed loop; returns the history rows of the training iterations."""
    fm_teacher = not any(o.startswith("method=") and o not in ("method=fmirl", "method=survival") for o in overrides)
    no_pretraining = ["discriminator.pretrain_steps=0"] if fm_teacher else []  # the other kinds have no such key
    cmd = [sys.executable, str(recipe_root / "recipes" / "fmirl_ppo.py"), f"task={task}", "eval.episodes=1",
           "eval.final_episodes=1", "task.max_episode_steps=50", *no_pretraining, "logger.backend=",
           "checkpoint.interval_batches=1000", *overrides, f"hydra.run.dir={run_dir}"]
    env = {**os.environ, "WANDB_MODE": "offline", "PYTHONPATH": os.pathsep.join(
        [str(recipe_root), *filter(None, [os.environ.get("PYTHONPATH")])])}
    before, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=recipe_root, env=env)
    wall, after = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    rows = [r for r in history if "time/iteration_s" in r]
    # the share of a core the run got (CPU time ÷ wall time of the whole process, one torch thread):
    # what its frames/s would be on an idle machine is about frames/s ÷ share
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    rows[-1]["cpu_share"] = min(1.0, cpu / wall)
    return rows


# ---------------------------------------------------------------------------------------------- imitation (peer)
def ensure_peer_venv(path: Path) -> Path:
    """The peer virtualenv's python, created with imitation 1.0.1 (+ stable-baselines3, gymnasium
    0.29, mujoco) on first use; reused when it imports imitation already."""
    python = path / "bin" / "python"
    check = [str(python), "-c",
             "import imitation, stable_baselines3, mujoco, imageio, gymnasium; gymnasium.make('Hopper-v4')"]
    if python.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return python
    print(f"creating the peer virtualenv {path} (imitation 1.0.1; a few minutes, once)", flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", "--clear", str(path)], check=True)
    pip = [str(python), "-m", "pip", "install", "-q"]
    import torch

    # the torch build of this venv when the index has it (a CPU wheel: no CUDA download), else its release
    if subprocess.run([*pip, f"torch=={torch.__version__}"]).returncode:
        subprocess.run([*pip, f"torch=={torch.__version__.split('+')[0]}"], check=True)
    subprocess.run([*pip, "imitation==1.0.1", "mujoco>=2.3.3,<3.3", "imageio"], check=True)
    subprocess.run(check, check=True)
    return python


def export_demos_npz(demos: str, path: Path) -> Path:
    """Our demonstrations as the arrays of imitation's ``Transitions`` (obs, acts, next_obs, dones)."""
    from torchrl_fmirl.data import load_demonstrations

    d = load_demonstrations(demos)
    np.savez(path, obs=d["observation"].numpy(), acts=d["action"].numpy(), next_obs=d["next", "observation"].numpy(),
             dones=d["next", "done"].reshape(-1).numpy())
    return path


def peer_imitation_gail(demos_npz: str, frames: int, seed: int) -> dict:
    """Runs INSIDE the peer venv: imitation's GAIL with IMITATION_GAIL_HOPPER; frames/s of ``train``."""
    import torch
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.data import types
    from imitation.data.wrappers import RolloutInfoWrapper
    from imitation.policies.base import NormalizeFeaturesExtractor
    from imitation.rewards.reward_nets import BasicRewardNet, NormalizedRewardNet
    from imitation.util.networks import RunningNorm
    from imitation.util.util import make_vec_env
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    s = IMITATION_GAIL_HOPPER
    rng = np.random.default_rng(seed)
    venv = make_vec_env(s["env"], rng=rng, n_envs=s["n_envs"], post_wrappers=[lambda env, _: RolloutInfoWrapper(env)])
    d = np.load(demos_npz)
    demos = types.Transitions(obs=d["obs"], acts=d["acts"], infos=np.array([{}] * len(d["obs"])),
                              next_obs=d["next_obs"], dones=d["dones"].astype(bool))
    learner = PPO(env=venv, policy="MlpPolicy", seed=seed, device="cpu", **s["ppo"], policy_kwargs=dict(
        activation_fn=torch.nn.ReLU, features_extractor_class=NormalizeFeaturesExtractor,
        features_extractor_kwargs=dict(normalize_class=RunningNorm), net_arch=[dict(pi=[64, 64], vf=[64, 64])]))
    reward_net = NormalizedRewardNet(BasicRewardNet(venv.observation_space, venv.action_space,
                                                    normalize_input_layer=RunningNorm),
                                     normalize_output_layer=RunningNorm)
    trainer = GAIL(demonstrations=demos, venv=venv, gen_algo=learner, reward_net=reward_net,
                   allow_variable_horizon=s["allow_variable_horizon"], **s["algorithm_kwargs"])
    t, cpu = time.perf_counter(), time.process_time()
    trainer.train(frames)
    dt, cpu = time.perf_counter() - t, time.process_time() - cpu
    return {"fps": frames / dt, "seconds": dt, "frames": frames, "cpu_share": min(1.0, cpu / dt)}


def imitation_fps(python: Path, demos_npz: Path, frames: int, out: Path) -> dict:
    cmd = [str(python), str(Path(__file__).resolve()), "--peer-imitation-gail", str(demos_npz), "--frames", str(frames),
           "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode:
        raise RuntimeError(f"imitation GAIL failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    return json.loads(out.read_text())


#: dense 256 x 256 layers' worth of matmuls in one SAC update (batch 256): its floor in units of one
#: ``batch x 256 x 256`` matmul, timed by benchmarks/sac_update.py in the same run
SAC_UPDATE_MATMULS = 16


def benchmark_json(script: str, *args: str) -> dict:
    """The last JSON line of ``benchmarks/<script>`` run with ``args``."""
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True, text=True,
                          cwd=ROOT)
    if proc.returncode:
        raise RuntimeError(f"{script} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def sac_update_ms(repeats: int) -> dict:
    """benchmarks/sac_update.py --compile (1 thread): the fused update's milliseconds, eager
    (``sac_update_ms``, comparable with earlier runs) and compiled (the trainer's default), and the
    compiled one ÷ its matmul floor (:data:`SAC_UPDATE_MATMULS` of the dense matmul it times beside)."""
    last = benchmark_json("sac_update.py", "--threads", "1", "--repeats", str(repeats), "--compile")
    ms = last.get("sac_update_ms", last.get("threads1", {}).get("sac_step_ms"))
    compiled = last["sac_update_ms_compiled"]
    floor_ms = SAC_UPDATE_MATMULS * last["threads1"]["dense256_us"] / 1e3
    return {"sac_update_ms": ms, "sac_update_ms_compiled": compiled, "sac_floor_ms": floor_ms,
            "sac_update_vs_floor": compiled / floor_ms, "sac_update": last}


def bc_step(repeats: int) -> dict:
    """benchmarks/bc_step.py: the FP (and DP) training step as the recipe runs it ÷ its matmul floor."""
    last = benchmark_json("bc_step.py", "--repeats", str(repeats))
    return {"fp_step_ms": last["fp_step_ms"], "fp_step_vs_floor": last["fp_step_vs_floor"],
            "dp_step_vs_floor": last["dp_step_vs_floor"], "fp_action_speedup": last["fp_action_speedup"],
            "bc_step": last}


def trained_close_regime_discriminator(steps: int):
    import torch

    from torchrl_fmirl import FlowMatchingDiscriminator

    torch.manual_seed(0)
    disc = FlowMatchingDiscriminator(11, 3, hidden_dim=128, num_layers=4, normalize_observations=False,
                                     time_sampling="stratified", noise_scale=1.0)
    mix = torch.randn(14, 14) / 14 ** 0.5
    expert = lambda n: torch.randn(n, 14) @ mix + 0.5  # noqa: E731
    agent = lambda n: torch.randn(n, 14) @ mix + 0.52  # noqa: E731  (close to the expert)
    opt = torch.optim.Adam(disc.parameters(), 1e-3)
    for _ in range(steps):
        e, a = expert(256), agent(256)
        loss = disc.fm_loss(e[:, :11], e[:, 11:], 1) + disc.fm_loss(a[:, :11], a[:, 11:], 0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return disc.eval(), expert


def reward_estimator(disc, data, S: int, crn: bool, repeats: int) -> dict:
    import torch

    with torch.no_grad():
        return _reward_estimator(disc, data, S, crn, repeats)


def _reward_estimator(disc, data, S: int, crn: bool, repeats: int) -> dict:
    import torch

    obs, act = data[:, :11], data[:, 11:]
    times, estimates = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        estimates.append(disc.logit(obs, act, num_samples=S, common_random_numbers=crn))
        times.append(time.perf_counter() - t)
    est = torch.stack(estimates)
    return {"transitions_per_s": data.shape[0] / statistics.median(times), "logit_std": float(est.std(0).mean())}


def latency(fn, x, calls: int) -> float:
    import torch

    times = []
    with torch.no_grad():
        for _ in range(10):
            fn(x)
        for _ in range(calls):
            t = time.perf_counter()
            fn(x)
            times.append(time.perf_counter() - t)
    return statistics.median(times)


def student_vs_fp(calls: int) -> dict:
    """The exported-student module vs the FP baseline actor (torchrl_fmirl.baselines,
    100 Euler steps, deterministic), both on one raw observation."""
    import torch
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.modules import MLP

    from torchrl_fmirl.baselines import FlowMatchingBCPolicy
    from torchrl_fmirl.training import DeployedPolicy

    obs_dim, act_dim = 11, 3
    student = DeployedPolicy(MLP(in_features=obs_dim, out_features=act_dim, num_cells=[256, 256]),
                             torch.zeros(obs_dim), torch.ones(obs_dim), -torch.ones(act_dim), torch.ones(act_dim))
    fp = FlowMatchingBCPolicy(obs_dim, act_dim, steps=100)
    td = TensorDict({"observation": torch.zeros(1, obs_dim)}, [1])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        s = latency(student, td["observation"], calls)
        f = latency(lambda t: fp(t.clone()), td, calls)
    return {"student_s": s, "fp_s": f, "ratio": s / f}


ROBOTICS_TASKS = ("fetch_pick", "hand_rotate", "antgoal")


def robotics_collection(task: str, frames: int) -> dict:
    """The recipe's collector on ``task`` (8 lean envs, ObservationNorm and the action clip inline,
    the student's Gaussian on tensors; the first batch left out) against raw MuJoCo stepping of the
    same envs in the same run: every ``mujoco.mj_step`` call the envs make (gymnasium's
    ``frame_skip``, gymnasium-robotics' ``n_substeps`` per env step) is timed, so the raw rate is the
    env steps over the time spent inside ``mj_step`` alone, on the states the episodes visit, and
    collection ÷ raw is the share of the collection time that is physics."""
    import mujoco
    import torch

    from torchrl_fmirl import make_student
    from torchrl_fmirl.envs import make_env
    from torchrl_fmirl.training.collection import LeanGaussianPolicy
    from torchrl_fmirl.training.collectors import make_collector
    from torchrl_fmirl.training.task import (
        NORM_KEY,
        TaskEnvFactory,
    )

    probe = make_env(task)
    obs_dim, act_dim = probe.observation_spec["observation"].shape[-1], probe.action_spec.shape[-1]
    probe.close()
    factory = TaskEnvFactory(task, {}, 8, 0, torch.zeros(obs_dim), torch.ones(obs_dim), "lean")
    actor, _ = make_student(obs_dim, act_dim, observation_key=NORM_KEY)
    fpb = 1000
    collector = make_collector(factory, LeanGaussianPolicy(actor), frames_per_batch=fpb, total_frames=frames + fpb)
    physics = [0.0]
    step = mujoco.mj_step

    def timed_step(*args, **kwargs):
        t = time.perf_counter()
        step(*args, **kwargs)
        physics[0] += time.perf_counter() - t

    n, t0 = 0, None
    try:
        with torch.no_grad():
            for batch in collector:
                if t0 is None:  # the first batch (env creation, warm-up) left out
                    mujoco.mj_step = timed_step  # the envs call it through the module: gymnasium and -robotics
                    t0 = time.perf_counter()
                    continue
                n += batch.numel()
        total = time.perf_counter() - t0
    finally:
        mujoco.mj_step = step
        collector.shutdown()
    return {"collect_fps": n / total, "raw_mujoco_steps_per_s": n / physics[0], "efficiency": physics[0] / total}


GRID_TASKS = ("pointmaze", "hopper", "walker2d", "fetch_pick", "hand_rotate", "antgoal")
GRID_METHODS = ("fmirl", "drail", "gail")
#: FP's gradient steps in a grid cell (benchmarks/learning.py's default BC budget)
GRID_BC_STEPS = 15_000


def task_frames_per_batch(recipe_root: Path, task: str) -> int:
    import yaml

    return int(yaml.safe_load((recipe_root / "recipes" / "config" / "task" / f"{task}.yaml").read_text())[
        "frames_per_batch"])


def grid_costs(recipe_root: Path, batches: int, bc_steps: int, speed: list[str], tmp: Path,
               tasks: tuple[str, ...] = GRID_TASKS) -> dict:
    """Minutes per 1M frames of each protocol=paper grid cell's recipe (task preset, fast profile),
    from ``batches`` timed batches after a first one left out (the warm-up; the compile of a 1M-frame
    run's PPO loss with it), without evaluation; and FP's minutes per :data:`GRID_BC_STEPS` steps
    from ``bc_steps`` timed steps (without evaluation or the compile, which a 15,000-step run does
    once: ``fp_compile_s``). One cell after another in one process, so every cell sees the same
    machine."""
    rows = {}
    for task in tasks:
        fpb = task_frames_per_batch(recipe_root, task)
        for method in GRID_METHODS:
            frames = fpb * (batches + 1)
            overrides = [f"method={method}", f"task={task}", "protocol=paper", f"collector.total_frames={frames}",
                         f"eval.interval_frames={100 * frames}", *speed]
            if speed == [] and "\nspeed:" in (recipe_root / "recipes" / "config" / "fmirl_ppo.yaml").read_text():
                overrides.append("speed.compile_ppo=true")  # what a 1M-frame cell compiles (auto)
            hist = run_recipe(overrides, tmp / f"cost_{task}_{method}", recipe_root, task=task)
            st = steady(hist, skip_first=True)
            rows[f"{task}/{method}"] = {"minutes_per_million_frames": 1e6 / st["fps"] / 60,
                                        "cpu_share": st.get("cpu_share"), "frames_per_batch": fpb}
            print(f"  {task} {method}: {rows[f'{task}/{method}']['minutes_per_million_frames']:.1f} min per 1M frames "
                  f"(core share {st.get('cpu_share', float('nan')):.2f})", flush=True)
        rows[f"{task}/fp"] = bc_cost(recipe_root, task, bc_steps, tmp / f"cost_{task}_fp", plain=bool(speed))
        print(f"  {task} fp: {rows[f'{task}/fp']['minutes_per_cell']:.1f} min per {GRID_BC_STEPS} steps", flush=True)
    return rows


BC_SPEED_OFF = ["speed.fused_bc=false", "speed.fused_adam=false", "speed.compile_bc=false",
                "speed.inference_kernels=false"]


def bc_cost(recipe_root: Path, task: str, steps: int, run_dir: Path, plain: bool) -> dict:
    """recipes/bc.py policy=fp protocol=paper on ``task``: the training time of ``steps`` steps after
    a first ``steps // 5`` (warm-up, the compile with it) from the run's metrics (``time/train_s``),
    scaled to :data:`GRID_BC_STEPS`; ``plain``: bc.py's speed switches off (where it has them),
    otherwise compiled as a 15,000-step run is."""
    warm = max(1, steps // 5)
    has_speed = "\nspeed:" in (recipe_root / "recipes" / "config" / "bc.yaml").read_text()
    speed = (BC_SPEED_OFF if plain else ["speed.compile_bc=true"]) if has_speed else []
    cmd = [sys.executable, str(recipe_root / "recipes" / "bc.py"), "policy=fp", f"task={task}", "protocol=paper",
           f"train.steps={warm + steps}", f"eval.interval_steps={warm}", "eval.episodes=1", "eval.final_episodes=1",
           "eval.num_envs=1", "task.max_episode_steps=5", "export=false", "logger.backend=", *speed,
           f"hydra.run.dir={run_dir}"]
    env = {**os.environ, "WANDB_MODE": "offline", "PYTHONPATH": os.pathsep.join(
        [str(recipe_root), *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=recipe_root, env=env)
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    at = {r["step"]: r["time/train_s"] for r in history}
    per_step = (at[warm + steps] - at[warm]) / steps
    return {"minutes_per_cell": per_step * GRID_BC_STEPS / 60, "step_ms": 1e3 * per_step}


def median_dict(runs: list[dict]) -> dict:
    return {k: statistics.median(r[k] for r in runs) for k in runs[0] if isinstance(runs[0][k], (int, float))}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    p.add_argument("--peer-venv", type=Path, default=DEFAULT_PEER_VENV)
    p.add_argument("--plain", action="store_true", help="this project's side with every speed switch off")
    p.add_argument("--recipe-root", type=lambda v: Path(v).resolve(), default=ROOT,
                   help="checkout whose recipes are timed")
    p.add_argument("--grid-costs", action="store_true",
                   help="only the cost table: minutes per 1M frames of each protocol=paper grid cell (task x "
                        f"{'/'.join(GRID_METHODS)}) and FP minutes per {GRID_BC_STEPS} steps (~30 min)")
    p.add_argument("--cost-batches", type=int, default=None, help="timed batches per cost-table cell (default 3, "
                   "quick 2)")
    p.add_argument("--cost-tasks", nargs="+", default=list(GRID_TASKS), choices=GRID_TASKS,
                   help="the cost table's tasks (default: all six)")
    p.add_argument("--peer-imitation-gail", metavar="DEMOS_NPZ", help=argparse.SUPPRESS)  # inside the peer venv
    p.add_argument("--frames", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.peer_imitation_gail:
        res = peer_imitation_gail(args.peer_imitation_gail, args.frames, 0)
        args.out.write_text(json.dumps(res))
        return res

    import torch

    quick, plain = args.quick, args.plain
    reps = args.repeats or (1 if quick else 3)
    sections = ["costs"] if args.grid_costs else [s for s in args.sections.split(",") if s]
    unknown = set(sections) - set(SECTIONS) - {"costs"}
    if unknown:
        raise SystemExit(f"--sections: unknown {sorted(unknown)}; choose from {SECTIONS}")
    torch.manual_seed(0)
    torch.set_num_threads(1)
    res: dict = {"quick": quick, "repeats": reps, "plain": plain, "recipe_root": str(args.recipe_root)}
    # the recipe's speed switches: off with --plain; none at all for a checkout without a speed section
    has_speed = "\nspeed:" in (args.recipe_root / "recipes" / "config" / "fmirl_ppo.yaml").read_text()
    speed = (SPEED_OFF if plain else []) if has_speed else []
    res["recipe_has_speed_section"] = has_speed
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        demos = hopper_demos(tmp)

        if "costs" in sections:  # the grid's cost table (--grid-costs)
            batches = args.cost_batches or (2 if quick else 3)
            print(f"grid costs: protocol=paper, fast profile, {batches} timed batches per cell after one left out",
                  flush=True)
            res["grid_costs"] = grid_costs(args.recipe_root, batches, 200 if quick else 500, speed, tmp,
                                           tuple(args.cost_tasks))
            res["grid_costs_batches"] = batches

        if "peer" in sections:  # 1. imitation's GAIL vs our GAIL and FM-IRL at imitation's settings
            frames = 16384 if quick else 49152
            python = ensure_peer_venv(args.peer_venv)
            npz = export_demos_npz(demos, tmp / "hopper_demos.npz")
            print("imitation 1.0.1 GAIL settings: " + json.dumps({**IMITATION_GAIL_HOPPER, "frames": frames}),
                  flush=True)
            ours = [*OUR_PEER_SETTINGS, f"demos.name={demos}", f"collector.total_frames={frames}",
                    f"eval.interval_frames={10 * frames}", *speed]
            print("ours: python recipes/fmirl_ppo.py task=hopper method=gail|fmirl " + " ".join(ours), flush=True)
            runs = {"imitation_gail": [], "gail": [], "fmirl": []}
            for i in range(reps):  # one after the other, interleaved over repetitions
                runs["imitation_gail"].append(imitation_fps(python, npz, frames, tmp / f"imitation_{i}.json"))
                for method in ("gail", "fmirl"):
                    rows = run_recipe([f"method={method}", *ours], tmp / f"peer_{method}_{i}", args.recipe_root)
                    runs[method].append(steady(rows, skip_first=False))
                print(f"  repetition {i}: imitation {runs['imitation_gail'][-1]['fps']:.0f}, gail "
                      f"{runs['gail'][-1]['fps']:.0f}, fmirl {runs['fmirl'][-1]['fps']:.0f} frames/s", flush=True)
            med = {k: median_dict(v) for k, v in runs.items()}
            imit = runs["imitation_gail"]
            # each repetition's ratio (its runs are minutes apart), median over the repetitions; the
            # *_cpu ratios divide each frames/s by the share of a core its process got (load-robust)
            ratio = {m: statistics.median(r["fps"] / i["fps"] for r, i in zip(runs[m], imit))
                     for m in ("gail", "fmirl")}
            ratio_cpu = {m: statistics.median((r["fps"] / r["cpu_share"]) / (i["fps"] / i["cpu_share"])
                                              for r, i in zip(runs[m], imit)) for m in ("gail", "fmirl")}
            res.update(peer_frames=frames, imitation_gail_fps=med["imitation_gail"]["fps"], gail_fps=med["gail"]["fps"],
                       fmirl_peer_settings_fps=med["fmirl"]["fps"], gail_vs_imitation_ratio=ratio["gail"],
                       fmirl_vs_imitation_ratio=ratio["fmirl"], gail_vs_imitation_ratio_cpu=ratio_cpu["gail"],
                       fmirl_vs_imitation_ratio_cpu=ratio_cpu["fmirl"],
                       peer_runs={k: [{"fps": r["fps"], "cpu_share": r.get("cpu_share")} for r in v]
                                  for k, v in runs.items()})
            print(f"imitation's Hopper GAIL settings, {frames} frames: imitation GAIL {res['imitation_gail_fps']:.0f}, "
                  f"our GAIL {res['gail_fps']:.0f} ({res['gail_vs_imitation_ratio']:.2f}x), FM-IRL "
                  f"{res['fmirl_peer_settings_fps']:.0f} ({res['fmirl_vs_imitation_ratio']:.2f}x) frames/s", flush=True)

        if "authors" in sections:  # 2. FM-IRL vs plain PPO at the authors' settings, + collection
            frames = 10240 if quick else 32768
            s = AUTHORS_SETTINGS
            ours = [f"demos.name={demos}", f"collector.total_frames={frames}",
                    f"collector.frames_per_batch={s['frames_per_batch']}", f"env.num_envs={s['num_envs']}",
                    f"ppo.epochs={s['epochs']}", f"ppo.num_minibatches={s['minibatches']}",
                    f"eval.interval_frames={10 * frames}",
                    *(speed or (["speed.compile_ppo=true"] if has_speed else []))]
            print("authors' settings: python recipes/fmirl_ppo.py task=hopper " + " ".join(ours), flush=True)
            plain_runs, fm_runs = [], []
            for i in range(reps):  # interleaved so that machine noise hits both alike
                plain_runs.append(plain_ppo_fps(frames, speed=not plain, compile=not plain))
                fm_runs.append(steady(run_recipe(ours, tmp / f"authors_{i}", args.recipe_root), skip_first=True))
                print(f"  repetition {i}: plain PPO {plain_runs[-1]['fps']:.0f}, FM-IRL {fm_runs[-1]['fps']:.0f} "
                      f"frames/s (collector {fm_runs[-1]['collect_fps']:.0f})", flush=True)
            pl, fm = median_dict(plain_runs), median_dict(fm_runs)
            overhead = statistics.median(f["fps"] / q["fps"] for f, q in zip(fm_runs, plain_runs))
            raw = statistics.median(raw_gym_steps_per_s(5000 if quick else 20000) for _ in range(reps))
            res.update(plain_ppo_fps=pl["fps"], fmirl_fps=fm["fps"], overhead_ratio=overhead,
                       raw_gym_steps_per_s=raw, recipe_collect_fps=fm["collect_fps"],
                       collection_efficiency=fm["collect_fps"] / raw,
                       plain_ppo_train_s_per_batch=pl["train_s_per_batch"],
                       fmirl_train_s_per_batch=fm["train_s_per_batch"],
                       # FM-IRL's own work per batch (teacher updates, reward, generator pool, the regularizer's
                       # share of the PPO epochs) over plain PPO's update of the same batch, per repetition
                       fm_work_vs_ppo_update=statistics.median(
                           (f["train_s_per_batch"] - q["train_s_per_batch"]) / q["train_s_per_batch"]
                           for f, q in zip(fm_runs, plain_runs)),
                       minutes_per_million_frames=1e6 / fm["fps"] / 60,
                       fmirl_cpu_share=fm.get("cpu_share"),
                       minutes_per_million_frames_idle_estimate=1e6 / fm["fps"] / 60 * fm.get("cpu_share", 1.0))
            print(f"authors' PPO settings: plain PPO {pl['fps']:.0f} fps, FM-IRL recipe {fm['fps']:.0f} fps "
                  "-> overhead "
                  f"ratio {res['overhead_ratio']:.2f}; collection {fm['collect_fps']:.0f} fps vs raw gym {raw:.0f} "
                  f"steps/s -> {res['collection_efficiency']:.2f}; {res['minutes_per_million_frames']:.1f} min per 1M "
                  f"frames (the run had {fm.get('cpu_share', float('nan')):.2f} of a core: ~"
                  f"{res['minutes_per_million_frames_idle_estimate']:.1f} min idle)", flush=True)

    if "sac" in sections:  # 3. one SAC update
        res.update(sac_update_ms(3 if quick else 5))
        print(f"SAC update (batch 256, 256x256, 1 thread): {res['sac_update_ms']:.2f} ms eager, "
              f"{res['sac_update_ms_compiled']:.2f} ms compiled ({res['sac_update_vs_floor']:.2f}x its floor of "
              f"{res['sac_floor_ms']:.2f} ms)", flush=True)

    if "bc" in sections:  # 3b. one FP / DP training step
        res.update(bc_step(3 if quick else 5))
        print(f"FP training step (batch 256, 4 x 256 field, 1 thread): {res['fp_step_ms']:.2f} ms, "
              f"{res['fp_step_vs_floor']:.2f}x its matmul floor (DP {res['dp_step_vs_floor']:.2f}x)", flush=True)

    if "robotics" in sections:  # 3c. the env-bound tasks' collection vs raw MuJoCo stepping
        rob = {t: robotics_collection(t, 4000 if quick else 16000) for t in ROBOTICS_TASKS}
        res.update(robotics=rob, robotics_collection_efficiency=min(r["efficiency"] for r in rob.values()))
        print("robotics collection ÷ raw mj_step: " + ", ".join(
            f"{t} {r['collect_fps']:.0f} / {r['raw_mujoco_steps_per_s']:.0f} = {r['efficiency']:.2f}"
            for t, r in rob.items()) + f" (min {res['robotics_collection_efficiency']:.2f})", flush=True)

    if "reward" in sections:  # 4. the CRN reward estimator
        disc, expert = trained_close_regime_discriminator(200 if quick else 1000)
        data = expert(4096)
        crn = reward_estimator(disc, data, 100, True, 3 if quick else 6)
        naive = reward_estimator(disc, data, 100, False, 3 if quick else 6)
        # naive std at S samples scales as 1/sqrt(S): samples it needs to match the CRN std at S = 100
        s_needed = 100 * (naive["logit_std"] / crn["logit_std"]) ** 2
        naive_throughput_at_equal_std = naive["transitions_per_s"] * 100 / s_needed
        res.update(reward_crn=crn, reward_naive=naive, naive_samples_for_equal_std=s_needed,
                   reward_speedup_at_equal_std=crn["transitions_per_s"] / naive_throughput_at_equal_std,
                   reward_speedup_at_equal_S=crn["transitions_per_s"] / naive["transitions_per_s"])
        print(f"reward S=100 on 4096: CRN {crn['transitions_per_s']:.0f}/s std {crn['logit_std']:.3g}; naive "
              f"{naive['transitions_per_s']:.0f}/s std {naive['logit_std']:.3g}; speed-up at equal std "
              f"{res['reward_speedup_at_equal_std']:.1f}x", flush=True)

    if "latency" in sections:  # 5. deployed student vs FP actor
        lat = student_vs_fp(50 if quick else 200)
        res.update(student_latency_s=lat["student_s"], fp_latency_s=lat["fp_s"],
                   student_vs_fp_latency_ratio=lat["ratio"])
        print(f"latency batch 1: student {lat['student_s'] * 1e6:.0f} us, FP (100 Euler) {lat['fp_s'] * 1e6:.0f} us "
              f"-> ratio {lat['ratio']:.4f}", flush=True)

    keys = ("gail_vs_imitation_ratio", "fmirl_vs_imitation_ratio", "overhead_ratio", "fm_work_vs_ppo_update",
            "collection_efficiency",
            "sac_update_ms", "sac_update_vs_floor", "fp_step_vs_floor", "robotics_collection_efficiency",
            "minutes_per_million_frames", "reward_speedup_at_equal_std", "student_vs_fp_latency_ratio")
    print(json.dumps({**{k: res.get(k) for k in keys}, "details": {k: v for k, v in res.items() if k not in keys}}))
    return res


if __name__ == "__main__":
    main()
