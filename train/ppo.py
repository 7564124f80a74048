"""The baseline a user would otherwise pick: Stable-Baselines3's PPO (default MLP policy)
trained on the batched arm (``arm_env.sb3.ArmSB3VecEnv``, the project's reward) and judged by
the same harness as every other controller.  Needs the ``[rl]`` extra.

    python train/ppo.py [--map wall] [--steps 1000000] [--arms 64] [--n-steps 256]
        [--trials 100] [--horizon 50] [--save-trajectories PATH] [--quick] [--seed 0]
        [--device cpu] [--logdir DIR] [--summary-json PATH]

Settings: SB3's PPO defaults except ``n_steps`` (steps per arm per rollout): 256 for 64
arms, a shorter rollout than SB3's default 2048, which reaches the goal far more often in
the same budget on this task.  The harness runs the deterministic policy (the mean action,
clipped to the bound by SB3).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from arm_env import ArmSim
from arm_env.episode import ArmEpisodes, ArmState
from arm_env.evaluate import HEADLINE_KEYS, evaluate, log_evaluation
from arm_env.planner import cached_plan
from arm_env.plant import split_state
from torchfuzzy.experiment import finish_run, parse, start_run


@dataclass
class Args:
    map: str = field(default="wall", metadata={"help": "shipped map name or map file path"})
    quick: bool = field(default=False, metadata={"help": "a CI-sized run"})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    sim_backend: str = field(
        default="auto", metadata={"help": "continuous collision: auto, eager or compiled"}
    )
    seed: int = field(default=0, metadata={"help": "random seed"})
    logdir: str = field(default="", metadata={"help": "TensorBoard folder"})
    summary_json: str = field(default="", metadata={"help": "write the final figures here"})
    save_trajectories: str = field(default="", metadata={"help": "save the trials' paths here"})
    trials: int = field(default=100, metadata={"help": "evaluation trials"})
    horizon: int = field(default=50, metadata={"help": "control steps per trial and episode"})
    steps: int = field(default=1_000_000, metadata={"help": "training budget, simulator steps"})
    arms: int = field(default=64, metadata={"help": "arms simulated together"})
    n_steps: int = field(default=256, metadata={"help": "PPO rollout length per arm"})


def main() -> None:
    args = parse(Args, __doc__.splitlines()[0])
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecMonitor

        from arm_env.sb3 import ArmSB3VecEnv
    except ImportError as err:
        raise SystemExit(f"train/ppo.py needs the [rl] extra ({err})") from err
    if args.quick:
        args.steps, args.arms, args.n_steps = min(args.steps, 2048), min(args.arms, 8), 64
        args.trials, args.horizon = min(args.trials, 16), min(args.horizon, 30)
    if min(args.steps, args.arms, args.n_steps) < 1:
        raise SystemExit("--steps, --arms and --n-steps must be positive")
    begin = time.perf_counter()
    writer, logdir = start_run("ppo", args)
    sim = ArmSim(args.map, device=args.device, backend=args.sim_backend)
    n = sim.n_joints
    env = VecMonitor(
        ArmSB3VecEnv(args.arms, sim=sim, max_episode_steps=args.horizon, seed=args.seed)
    )
    model = PPO(
        "MlpPolicy", env, n_steps=args.n_steps, seed=args.seed, device=args.device,
        tensorboard_log=str(logdir), verbose=0,
    )  # fmt: skip
    train_begin = time.perf_counter()
    model.learn(args.steps, tb_log_name="ppo")
    train_seconds = time.perf_counter() - train_begin
    model.save(logdir / "ppo.zip")

    episodes = ArmEpisodes(sim, args.horizon)

    def actor(state: torch.Tensor) -> torch.Tensor:
        """Plant states → the policy's mean actions on their observations (Table 1.1)."""
        q, goal = split_state(state, n)
        elapsed = torch.zeros(q.shape[0], dtype=torch.long, device=q.device)
        observation = episodes.observe(ArmState(q=q, goal=goal, elapsed=elapsed))
        action, _ = model.predict(observation.cpu().numpy().astype(np.float32), deterministic=True)
        return torch.as_tensor(action, device=state.device, dtype=state.dtype)

    evaluation = evaluate(
        sim, actor, args.trials, args.horizon, torch.Generator().manual_seed(args.seed + 1),
        plan=cached_plan(sim),
    )  # fmt: skip
    log_evaluation(writer, "evaluation", sim, evaluation, folder=logdir)
    if args.save_trajectories:
        evaluation.save_trajectories(args.save_trajectories, sim)
    figures = evaluation.summary()
    summary = {
        "map": sim.map.name,
        "sim_backend": sim.ccd.backend,
        "controller": "ppo",
        **{k: figures[k] for k in HEADLINE_KEYS},
        "mean_steps": figures["mean_steps"],
        "blocked_step_fraction": figures["blocked_step_fraction"],
        "trials": args.trials,
        "horizon": args.horizon,
        "train_steps": int(model.num_timesteps),
        "arms": args.arms,
        "n_steps": args.n_steps,
        "train_seconds": train_seconds,
        "seconds": time.perf_counter() - begin,
    }
    finish_run(writer, logdir, summary, args.summary_json or None)


if __name__ == "__main__":
    main()
