"""The batched pendulum plant against Gymnasium's own ``Pendulum-v1``, step for step."""

import math

import gymnasium
import numpy as np
import pytest
import torch

from torchfuzzy.control import BoxSearch, Rewarder, rollout
from torchfuzzy.control.pendulum import (
    EPISODE_STEPS,
    Pendulum,
    angle_normalize,
    pendulum_features,
    pendulum_reward,
    sample_states,
    state_from_observation,
)


def test_the_plant_steps_like_gymnasium_from_the_same_states_and_actions():
    g = torch.Generator().manual_seed(0)
    env = gymnasium.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    plant = Pendulum()
    # every angle and speed, torques inside and beyond the bound (clipped by both)
    states = sample_states(400, g, high=(3 * math.pi, 9.0))
    actions = (torch.rand(400, 1, generator=g, dtype=torch.float64) * 6 - 3).float()
    step = plant.transition(states, actions.double())
    reward = pendulum_reward(states, actions)
    for i in range(400):
        env.state = states[i].numpy().copy()
        obs, r, terminated, truncated, _ = env.step(actions[i].numpy())
        assert not terminated and not truncated
        np.testing.assert_array_equal(env.state, step.next_state[i].numpy())
        assert r == float(reward[i])
        np.testing.assert_array_equal(obs, pendulum_features(step.next_state[i : i + 1])[0]
                                      .mul(torch.tensor([1.0, 1.0, 8.0], dtype=torch.float64))
                                      .float().numpy())  # fmt: skip


def test_a_whole_episode_follows_gymnasium_and_the_time_limit():
    env = gymnasium.make("Pendulum-v1")
    obs, _ = env.reset(seed=3)
    state = torch.as_tensor(env.unwrapped.state, dtype=torch.float64)[None]
    torques = np.sin(np.arange(EPISODE_STEPS) / 7.0).astype(np.float32) * 2.5
    total, steps = 0.0, 0
    done = False
    while not done:
        obs, r, terminated, truncated, _ = env.step(torques[steps : steps + 1])
        total += r
        steps += 1
        done = terminated or truncated
    assert steps == EPISODE_STEPS and truncated
    actions = iter(torch.as_tensor(torques, dtype=torch.float64)[:, None, None])
    run = rollout(lambda s: next(actions), Pendulum(), state, EPISODE_STEPS,
                  Rewarder(pendulum_reward))  # fmt: skip
    assert bool(run.truncated[-1].all()) and not bool(run.terminated.any())
    assert float(run.reward.sum()) == pytest.approx(total, rel=0, abs=1e-9)
    np.testing.assert_array_equal(run.next_state[-1, 0].numpy(), env.unwrapped.state)


def test_observations_give_back_the_state_and_bad_input_is_refused():
    state = torch.tensor([[0.3, -2.0], [-3.0, 7.5]], dtype=torch.float64)
    obs = torch.stack([state[:, 0].cos(), state[:, 0].sin(), state[:, 1]], -1)
    torch.testing.assert_close(state_from_observation(obs), state)
    torch.testing.assert_close(angle_normalize(torch.tensor([3 * math.pi / 2])),
                               torch.tensor([-math.pi / 2]))  # fmt: skip
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        state_from_observation(torch.zeros(2, 2))
    with pytest.raises(ValueError, match="finite"):
        Pendulum().transition(torch.tensor([[math.nan, 0.0]]), torch.zeros(1, 1))
    with pytest.raises(ValueError, match="shape"):
        Pendulum().transition(torch.zeros(2, 3), torch.zeros(2, 1))


def test_box_search_with_a_rewarder_looks_one_step_ahead():
    """With the value of the upright state only, the search that adds the step's reward
    prefers the torque that costs least where the value cannot tell the candidates apart."""
    state = torch.zeros(3, 2, dtype=torch.float64)  # upright, at rest: any small torque
    flat = BoxSearch(-2.0, 2.0, 1, candidates=64, rewarder=pendulum_reward, gamma=0.9,
                     generator=torch.Generator().manual_seed(0))  # fmt: skip
    action = flat(state, Pendulum(), lambda s: torch.zeros(s.shape[0], dtype=s.dtype))
    assert bool((action.abs() <= 0.2).all())  # the effort cost is the only difference
    # and the value of the predicted state still counts, discounted
    toward = BoxSearch(-2.0, 2.0, 1, candidates=64, rewarder=pendulum_reward, gamma=0.9,
                       generator=torch.Generator().manual_seed(0))  # fmt: skip
    action = toward(state, Pendulum(), lambda s: 1000 * s[:, 1])  # value in the speed
    assert bool((action == 2.0).all())  # the top corner of the box
    with pytest.raises(ValueError, match="gamma"):
        BoxSearch(-1.0, 1.0, 1, rewarder=pendulum_reward, gamma=0.0)
