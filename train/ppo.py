"""The baseline a user would otherwise pick: Stable-Baselines3's PPO (default MLP policy)
trained on the batched arm (``arm_env.adapters.sb3.ArmSB3VecEnv``, the project's reward)
and judged by the same harness as every other controller.  Needs the ``[rl]`` extra.

    python train/ppo.py [--map wall] [--steps 1000000] [--arms 64] [--n-steps 256]
        [--trials 100] [--horizon 50] [--save-trajectories PATH] [--quick] [--seed 0]
        [--device cpu] [--logdir DIR] [--summary-json PATH]

Settings: SB3's PPO defaults except ``n_steps`` (steps per arm per rollout): 256 for 64
arms, a shorter rollout than SB3's default 2048, which reaches the goal far more often in
the same budget on this task.  Its Adam takes torch's multi-tensor update (``ADAM``): the
same updates, a quarter less time on the CPU.  The harness runs the deterministic policy
(the mean action, clipped to the bound by SB3).
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import io
import time
from dataclasses import dataclass

import numpy as np
import torch

from arm_env.control.episode import ArmEpisodes, ArmState
from arm_env.control.plant import split_state
from arm_env.harness.evaluate import evaluate, harness_generator
from arm_env.planning.planner import cached_plan
from experiment_tools.arm_runs import ControlArgs, finish_evaluation, three_segments_only
from experiment_tools.experiment import option, parse, run_main, start_run
from torchfuzzy.distributed import atomic_write

#: SB3's optimiser settings for PPO (Adam, ``eps=1e-5``) with torch's multi-tensor update.
#: torch takes it by default only on GPUs; on the CPU it updates one parameter tensor at a
#: time, and for this small policy that loop is a quarter of the training time.  The update
#: is the same bit for bit (``tests/arm_env/test_gym_env.py`` trains both ways, compares)
ADAM = {"eps": 1e-5, "foreach": True}


@dataclass
class Args(ControlArgs):
    steps: int = option(1_000_000, "training budget, simulator steps", interval="[1, inf)")
    arms: int = option(64, "arms simulated together", interval="[1, inf)")
    n_steps: int = option(256, "PPO rollout length per arm", interval="[1, inf)")


def main() -> None:
    args = parse(Args, __doc__)
    three_segments_only(args, "train/ppo.py")
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecMonitor

        from arm_env.adapters.sb3 import ArmSB3VecEnv
    except ImportError as err:
        raise SystemExit(f"train/ppo.py needs the [rl] extra ({err})") from err
    if args.quick:
        args.steps, args.arms, args.n_steps = min(args.steps, 2048), min(args.arms, 8), 64
        args.trials, args.horizon = min(args.trials, 16), min(args.horizon, 30)
    begin = time.perf_counter()
    writer, logdir = start_run("ppo", args)
    sim = args.make_sim()
    n = sim.n_joints
    env = VecMonitor(
        ArmSB3VecEnv(args.arms, sim=sim, max_episode_steps=args.horizon, seed=args.seed)
    )
    model = PPO(
        "MlpPolicy", env, n_steps=args.n_steps, seed=args.seed, device=args.device,
        policy_kwargs={"optimizer_kwargs": ADAM}, tensorboard_log=str(logdir), verbose=0,
    )  # fmt: skip
    train_begin = time.perf_counter()
    model.learn(args.steps, tb_log_name="ppo")
    train_seconds = time.perf_counter() - train_begin
    saved = io.BytesIO()  # through the atomic write, as every file of a run
    model.save(saved)
    atomic_write(logdir / "ppo.zip", saved.getvalue())

    episodes = ArmEpisodes(sim, args.horizon)

    def actor(state: torch.Tensor) -> torch.Tensor:
        """Plant states → the policy's mean actions on their observations (Table 1.1)."""
        q, goal = split_state(state, n)
        elapsed = torch.zeros(q.shape[0], dtype=torch.long, device=q.device)
        observation = episodes.observe(ArmState(q=q, goal=goal, elapsed=elapsed))
        action, _ = model.predict(observation.cpu().numpy().astype(np.float32), deterministic=True)
        return torch.as_tensor(action, device=state.device, dtype=state.dtype)

    evaluation = evaluate(
        sim, actor, args.trials, args.horizon, harness_generator(args.seed), plan=cached_plan(sim)
    )
    figures = {
        "train_steps": int(model.num_timesteps),
        "arms": args.arms,
        "n_steps": args.n_steps,
        "train_seconds": train_seconds,
    }
    identity = {"controller": "ppo"}
    finish_evaluation(writer, logdir, sim, evaluation, args, identity, figures, begin)


if __name__ == "__main__":
    run_main(main)
