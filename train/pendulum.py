"""A second plant: Gymnasium's Pendulum-v1 swing-up, controlled through the same library
classes as the arm — ADHDP (Si & Wang 2001) and a TD(λ) critic with evaluator-based control
through the model — beside Stable-Baselines3's PPO and SAC with the RL Zoo's settings.

    python train/pendulum.py [--controllers adhdp,td-evaluator,ppo,sac] [--episodes 100]
        [--quick] [--seed 0] [--device cpu] [--logdir DIR] [--summary-json PATH]

The library's controllers learn on the batched torch plant (``torchfuzzy.control.pendulum``,
Gymnasium's dynamics step for step); every controller is judged on Gymnasium's own
``Pendulum-v1``: the return of ``--episodes`` episodes of 200 steps from the resets of seeds
``--eval-seed`` … ``--eval-seed + episodes − 1``, the same for every row.

- ``adhdp``: :class:`~torchfuzzy.control.ADHDP`, stable form (replay, target networks, policy
  delay, target smoothing), MLP actor and critic, learning online on a batch of pendulums
  from Gymnasium's reset distribution (``Mocca(...).run("exploitation")``).
- ``td-evaluator``: :class:`~torchfuzzy.control.TDCritic` learning the discounted return of
  the pendulum's reward (``rewards=True``) by TD(λ) from its own dreams (the plant's model
  preset to random states, ε-greedy), with
  :class:`~torchfuzzy.control.EvaluatorControl`: every step a
  :class:`~torchfuzzy.control.BoxSearch` over torques through the model, each candidate
  valued ``r(s, a) + γ V(s')`` (:func:`~torchfuzzy.control.train_td`).
- ``ppo``, ``sac``: Stable-Baselines3 with the RL Zoo's tuned Pendulum-v1 hyper-parameters
  (``hyperparams/ppo.yml`` and ``hyperparams/sac.yml`` of DLR-RM/rl-baselines3-zoo: PPO 4
  envs, 10⁵ steps, n_steps 1024, γ 0.9, GAE λ 0.95, 10 epochs, lr 1e-3, clip 0.2, gSDE
  sampled every 4 steps; SAC 2·10⁴ steps, lr 1e-3, the rest SB3's defaults).

``--summary-json`` writes ``{"rows": [{"controller", "mean_return", "std_return",
"train_seconds", …}, …]}``; ``pendulum.md`` holds the table, TensorBoard the learning curves.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from experiment_tools.experiment import (
    RunArgs,
    finish_table,
    option,
    parse,
    run_main,
    start_run,
)
from torchfuzzy import MLP
from torchfuzzy.control import (
    ADHDP,
    BoxSearch,
    EvaluatorControl,
    Mocca,
    Rewarder,
    TDConfig,
    TDCritic,
    train_td,
)
from torchfuzzy.control.pendulum import (
    EPISODE_STEPS,
    MAX_TORQUE,
    RESET_HIGH,
    Pendulum,
    pendulum_features,
    pendulum_reward,
    sample_states,
    state_from_observation,
)

CONTROLLERS = {
    "adhdp": "ADHDP, stable form (MLP actor and critic)",
    "td-evaluator": "TD(λ) MLP critic, evaluator-based control through the model",
    "ppo": "Stable-Baselines3 PPO, RL Zoo settings",
    "sac": "Stable-Baselines3 SAC, RL Zoo settings",
}
COLUMNS = ("mean_return", "std_return", "min_return", "train_seconds", "train_steps")
ENV_ID = "Pendulum-v1"


@dataclass
class Args(RunArgs):
    controllers: str = option("adhdp,td-evaluator,ppo,sac", "comma-separated rows")
    episodes: int = option(100, "Gymnasium episodes per row", interval="[1, inf)")
    eval_seed: int = option(1000, "the first evaluation episode's reset seed")
    gamma: float = option(0.98, "discount per step (library controllers)", interval="(0, 1)")
    adhdp_rounds: int = option(25, "ADHDP: episodes per pendulum", interval="[1, inf)")
    adhdp_pendulums: int = option(4, "ADHDP: pendulums learnt from at once", interval="[1, inf)")
    td_rounds: int = option(25, "TD: rounds of dreams", interval="[1, inf)")
    td_dreams: int = option(256, "TD: dreams per round", interval="[1, inf)")
    td_steps: int = option(100, "TD: steps per dream", interval="[1, inf)")
    candidates: int = option(16, "TD: torques tried per step", interval="[1, inf)")
    ppo_steps: int = option(100_000, "PPO: environment steps (RL Zoo: 1e5)", interval="[1, inf)")
    sac_steps: int = option(20_000, "SAC: environment steps (RL Zoo: 2e4)", interval="[1, inf)")


Act = Callable[[np.ndarray], np.ndarray]  # Gymnasium observations (E, 3) → actions (E, 1)


def gym_returns(act: Act, episodes: int, seed: int) -> np.ndarray:
    """The return of each of ``episodes`` Gymnasium ``Pendulum-v1`` episodes (200 steps),
    episode ``i`` reset with seed ``seed + i``, all run as one vector of environments."""
    import gymnasium

    envs = gymnasium.make_vec(ENV_ID, num_envs=episodes, vectorization_mode="sync")
    obs, _ = envs.reset(seed=[seed + i for i in range(episodes)])
    total = np.zeros(episodes)
    for _ in range(EPISODE_STEPS):
        obs, reward, terminated, truncated, _ = envs.step(act(obs).astype(np.float32))
        total += reward
    envs.close()
    if not bool(truncated.all()) or bool(terminated.any()):
        raise RuntimeError("Pendulum-v1 episodes should end by the time limit alone")
    return total


def torch_act(controller: Callable[[Tensor], Tensor]) -> Act:
    """A controller of plant states as an actor of Gymnasium observations."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return controller(state_from_observation(torch.as_tensor(obs))).numpy()

    return act


def _warmup(args: Args) -> int:
    """ADHDP's warm-up, in control steps: 1 000 transitions over all pendulums, or half of
    all a run makes where that is fewer (a ``--quick`` run's single round)."""
    transitions = min(1000, args.adhdp_rounds * args.adhdp_pendulums * EPISODE_STEPS // 2)
    return max(1, transitions // args.adhdp_pendulums)


def train_adhdp(args: Args, writer, g: torch.Generator) -> tuple[Act, dict]:
    actor = MLP(3, (256, 256), 1, activation="relu", dtype=torch.float64)
    critic = MLP(4, (256, 256), 1, activation="relu", dtype=torch.float64)
    adhdp = ADHDP(
        actor, critic, MAX_TORQUE, pendulum_features, form="stable", gamma=args.gamma,
        exploration=0.1, batch_size=256, updates=args.adhdp_pendulums,
        warmup=_warmup(args), generator=g,
    )  # fmt: skip
    mocca = Mocca(
        plant=Pendulum(), policy=adhdp.behaviour, rewarder=Rewarder(pendulum_reward),
        learner=adhdp,
    )  # fmt: skip
    for round_ in range(args.adhdp_rounds):
        starts = sample_states(args.adhdp_pendulums, g, RESET_HIGH)
        done = mocca.run("exploitation", starts, EPISODE_STEPS)
        writer.add_scalar("adhdp/train_return", float(done.reward.sum(0).mean()), round_)
        writer.add_scalar("adhdp/td_error", adhdp.last["td_error"], round_)
    steps = args.adhdp_rounds * args.adhdp_pendulums * EPISODE_STEPS
    return torch_act(adhdp.actor), {"train_steps": steps, "critic_steps": adhdp.critic_steps}


def train_td_evaluator(args: Args, writer, g: torch.Generator) -> tuple[Act, dict]:
    function = MLP(3, (64, 64), 1, activation="tanh", dtype=torch.float64)
    critic = TDCritic(
        function, pendulum_features, args.gamma, lam=0.8, lr=1e-3, rewards=True, scale=100.0
    )
    search = BoxSearch(
        -MAX_TORQUE, MAX_TORQUE, 1, candidates=args.candidates, rewarder=pendulum_reward,
        gamma=args.gamma, generator=g,
    )  # fmt: skip
    # the plant is stateless: it is its own fixed model, which the search plans through
    controller = EvaluatorControl(critic, search, Pendulum(), rewarder=Rewarder(pendulum_reward))
    config = TDConfig(
        epochs=0, online_rounds=args.td_rounds, online_batch=args.td_dreams,
        online_steps=args.td_steps, online_epochs=3, epsilon=0.1, bound=MAX_TORQUE,
    )  # fmt: skip
    info = train_td(critic, None, config, controller, lambda n: sample_states(n, g),
                    generator=g, writer=writer)  # fmt: skip
    steps = args.td_rounds * args.td_dreams * args.td_steps
    return torch_act(controller.act), {"train_steps": steps, **info}


def train_sb3(name: str, args: Args, logdir) -> tuple[Act, dict]:
    try:
        from stable_baselines3 import PPO, SAC
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError as err:
        raise SystemExit(f"the {name} row needs the [rl] extra ({err})") from err
    log = str(logdir / name)
    if name == "ppo":  # RL Zoo, hyperparams/ppo.yml, Pendulum-v1
        env = make_vec_env(ENV_ID, n_envs=4, seed=args.seed)
        model = PPO(
            "MlpPolicy", env, n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10,
            ent_coef=0.0, learning_rate=1e-3, clip_range=0.2, use_sde=True,
            sde_sample_freq=4, seed=args.seed, device=args.device, tensorboard_log=log,
        )  # fmt: skip
        steps = args.ppo_steps
    else:  # RL Zoo, hyperparams/sac.yml, Pendulum-v1
        env = make_vec_env(ENV_ID, n_envs=1, seed=args.seed)
        model = SAC("MlpPolicy", env, learning_rate=1e-3, seed=args.seed, device=args.device,
                    tensorboard_log=log)  # fmt: skip
        steps = args.sac_steps
    model.learn(total_timesteps=steps)

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    return act, {"train_steps": int(model.num_timesteps)}


def main() -> None:
    args = parse(Args, __doc__)
    names = [v for v in args.controllers.split(",") if v]
    unknown = [v for v in names if v not in CONTROLLERS]
    if unknown or not names:
        raise SystemExit(f"--controllers: unknown {unknown}; valid: {', '.join(CONTROLLERS)}")
    if args.quick:
        args.cap(episodes=4, adhdp_rounds=1, adhdp_pendulums=2, td_rounds=2, td_dreams=16)
        args.cap(td_steps=20, ppo_steps=4096, sac_steps=200)
    begin = time.perf_counter()
    writer, logdir = start_run("pendulum", args)
    rows = []
    for name in names:
        g = torch.Generator().manual_seed(args.seed)
        torch.manual_seed(args.seed)
        start = time.perf_counter()
        if name == "adhdp":
            act, extra = train_adhdp(args, writer, g)
        elif name == "td-evaluator":
            act, extra = train_td_evaluator(args, writer, g)
        else:
            act, extra = train_sb3(name, args, logdir)
        train_seconds = time.perf_counter() - start
        returns = gym_returns(act, args.episodes, args.eval_seed)
        rows.append({
            "controller": name, "mean_return": float(returns.mean()),
            "std_return": float(returns.std()), "min_return": float(returns.min()),
            "train_seconds": train_seconds, **extra,
        })  # fmt: skip
        print(f"{name}: return {returns.mean():.1f} ± {returns.std():.1f} "
              f"({train_seconds:.0f} s)", flush=True)  # fmt: skip
    figures = {
        "env": ENV_ID,
        "episodes": args.episodes,
        "eval_seed": args.eval_seed,
        "seconds": time.perf_counter() - begin,
    }
    finish_table(
        writer, logdir, "pendulum", rows, "controller", COLUMNS, figures, args.summary_json
    )


if __name__ == "__main__":
    run_main(main)
