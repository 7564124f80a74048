import runpy
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import arm_env  # noqa: F401  (registers the environments)
from arm_env.adapters.sb3 import ArmSB3VecEnv
from arm_env.control.episode import progress_reward

ROOT = Path(__file__).resolve().parents[2]


def start_one_step_from_the_goal(sim):
    """A free start outside the goal whose step of +0.1 rad per joint lands in it."""
    candidates = sim.sample_free(20000, torch.Generator().manual_seed(0))
    dq = torch.full((3,), 0.1, dtype=candidates.dtype)
    starts = candidates[sim.reached(candidates)] - dq
    ok = ~sim.reached(starts) & ~sim.collides(starts) & sim.reached(sim.step(starts, dq).q)
    return starts[ok][0], dq


def test_the_registered_wall_env_passes_gymnasiums_checker():
    env = gymnasium.make("arm_env/Wall-v0")
    check_env(env.unwrapped)
    check_env(gymnasium.make("arm_env/Wall-v0", render_mode="rgb_array").unwrapped)
    assert env.observation_space.shape == (10,) and env.action_space.shape == (3,)


def test_any_map_file_makes_an_env(tmp_path):
    text = "\n".join(["." * 12, "..##........", "..........G."] + ["." * 12] * 9)
    path = tmp_path / "tiny.txt"
    path.write_text(text + "\n")
    env = gymnasium.make("arm_env/Arm-v0", map=str(path), max_episode_steps=3)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(3):
        obs, reward, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
    assert truncated and not terminated  # standing still never reaches the goal
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(3, np.nan, np.float32))


def test_the_env_rewards_progress_and_terminates_at_the_goal():
    env = gymnasium.make("arm_env/Open-v0").unwrapped
    sim = env.sim
    start, dq = start_one_step_from_the_goal(sim)
    obs, _ = env.reset(options={"q": start.numpy()})
    np.testing.assert_allclose(obs[:3], start.numpy(), rtol=1e-6)
    obs, reward, terminated, truncated, info = env.step(dq.numpy().astype(np.float32))
    assert terminated and not truncated
    step = sim.step(start[None], dq.float().double()[None])
    before = float(sim.distance(start[None])[0])
    # by hand: progress, the effort, the goal bonus (no contact)
    expected = before - float(step.distance[0]) - sim.params.effort_weight * float(step.effort[0])
    # the distance field is float32: the reward carries its rounding (~1e-7 of ~100)
    assert reward == pytest.approx(expected + 100.0, abs=1e-4)
    got = progress_reward(
        sim, torch.tensor([before]), step.distance, step.effort, step.reached, step.blocked
    )
    assert float(got[0]) == pytest.approx(reward, abs=1e-6)


def test_the_sb3_vec_env_follows_sb3s_autoreset():
    env = ArmSB3VecEnv(4, "open", max_episode_steps=3, seed=1)
    obs = env.reset()
    assert obs.shape == (4, 10) and obs.dtype == np.float32
    sim = env.sim
    start, dq = start_one_step_from_the_goal(sim)
    q = env._state.q.clone()
    q[0] = start
    env._state = env._state.replace(q=q)
    obs, reward, done, infos = env.step(np.stack([dq.numpy()] + [np.zeros(3)] * 3))
    assert done.tolist() == [True, False, False, False]
    assert infos[0]["TimeLimit.truncated"] is False and "terminal_observation" in infos[0]
    assert reward[0] > 90  # the goal bonus
    # the arm that reached the goal starts again at once, away from where it ended
    assert not np.allclose(obs[0], infos[0]["terminal_observation"])
    assert not bool(sim.reached(torch.from_numpy(obs[:1, :3]).double())[0])
    for _ in range(2):
        obs, reward, done, infos = env.step(np.zeros((4, 3), np.float32))
    assert done.tolist() == [False, True, True, True]  # the time limit of the other three
    assert all(infos[i]["TimeLimit.truncated"] for i in (1, 2, 3))
    np.testing.assert_allclose(infos[1]["terminal_observation"][:3], q[1].numpy(), rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 3), np.float32))


def test_ppo_trains_on_the_sb3_vec_env(tmp_path, monkeypatch):
    from stable_baselines3 import PPO

    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))  # SB3's logger folder (else under /tmp)
    env = ArmSB3VecEnv(8, "wall", max_episode_steps=10)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (8, 3)


def test_train_ppos_multi_tensor_adam_updates_as_sb3s_default_does(tmp_path, monkeypatch):
    """train/ppo.py gives SB3's Adam torch's multi-tensor update for speed; the policy it
    trains must be SB3's default one, bit for bit."""
    from stable_baselines3 import PPO

    adam = runpy.run_path(str(ROOT / "train" / "ppo.py"), run_name="ppo")["ADAM"]
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))
    policies = []
    for kwargs in ({}, {"policy_kwargs": {"optimizer_kwargs": adam}}):
        env = ArmSB3VecEnv(8, "wall", max_episode_steps=10, seed=0)
        model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=2, seed=0, **kwargs)
        untrained = {k: v.clone() for k, v in model.policy.state_dict().items()}
        model.learn(512)
        policies.append(model.policy)
    default, multi_tensor = (policy.optimizer.param_groups[0] for policy in policies)
    assert default["foreach"] is None and multi_tensor["foreach"] is True  # on the CPU: a loop
    assert default["eps"] == multi_tensor["eps"] == 1e-5
    first, second = (policy.state_dict() for policy in policies)
    assert not torch.equal(first["action_net.weight"], untrained["action_net.weight"])
    for name, tensor in first.items():
        assert torch.equal(tensor, second[name]), name


def test_make_sets_the_time_limit_and_the_spec_says_it():
    assert gymnasium.spec("arm_env/Wall-v0").max_episode_steps == 50
    for limit in (100, 7):
        env = gymnasium.make("arm_env/Wall-v0", max_episode_steps=limit)
        assert env.spec.max_episode_steps == limit
        env.reset(seed=0)
        steps, truncated, terminated = 0, False, False
        while not (truncated or terminated):
            _, _, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
            steps += 1
        assert truncated and not terminated and steps == limit  # standing still: the limit
    env = gymnasium.make("arm_env/Wall-v0")  # the spec's 50
    env.reset(seed=0)
    for _ in range(50):
        _, _, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
    assert truncated


def test_make_vec_gives_the_batched_vector_env():
    from arm_env.adapters.vector_env import ArmVectorEnv

    envs = gymnasium.make_vec(
        "arm_env/Wall-v0", num_envs=6, vectorization_mode="vector_entry_point"
    )
    assert isinstance(envs, ArmVectorEnv) and envs.num_envs == 6
    assert envs.max_episode_steps == 50
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (6, 10)
    short = gymnasium.make_vec(
        "arm_env/Wall-v0", num_envs=2, vectorization_mode="vector_entry_point",
        max_episode_steps=4,
    )  # fmt: skip
    assert short.max_episode_steps == 4


def test_unseeded_envs_draw_fresh_entropy_and_seeded_ones_repeat():
    from arm_env.adapters.vector_env import ArmVectorEnv

    first, second = ArmVectorEnv(4).reset()[0], ArmVectorEnv(4).reset()[0]
    assert not np.allclose(first, second)
    np.testing.assert_array_equal(
        ArmVectorEnv(4).reset(seed=3)[0], ArmVectorEnv(4).reset(seed=3)[0]
    )
    single = [gymnasium.make("arm_env/Wall-v0").reset()[0] for _ in range(2)]
    assert not np.allclose(*single)
