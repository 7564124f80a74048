"""The arm's side of the critics: end values, datasets, wall states, the candidate check,
the value error against the planner, and evaluator-based control with the exact value."""

import math

import numpy as np
import pytest
import torch

from arm_env import ArmSim, wrap_angle
from arm_env.control.critics import node_moves
from arm_env.control.plant import ArmPlant, split_state
from arm_env.control.value import (
    angle_features,
    collision_states,
    end_values,
    path_dataset,
    straight_move_clear,
    tip_speed,
    value_error,
    value_slice,
    value_slice_image,
)
from arm_env.exploration.explore import fracture
from arm_env.harness.evaluate import evaluate
from arm_env.planning.planner import plan
from torchfuzzy.control import Mocca, StateSearch

STEP = math.pi / 10  # a coarse arm keeps the exact plan to seconds


@pytest.fixture(scope="module")
def solved():
    sim = ArmSim("wall", max_step=STEP, dtype=torch.float64)
    return sim, plan(sim)


def test_angle_features_join_the_two_ends_of_the_circle():
    a = angle_features(torch.tensor([[math.pi - 1e-9, 0.0, 0.0]], dtype=torch.float64))
    b = angle_features(torch.tensor([[-math.pi + 1e-9, 0.0, 0.0]], dtype=torch.float64))
    assert float((a - b).norm()) < 1e-8


def test_path_values_on_fractured_paths(solved):
    sim, p = solved
    # two paths: the planner's optimal one (reaches the goal) and a standing one (ends short)
    start = sim.sample_free(1, torch.Generator().manual_seed(0), outside_goal=True)[0]
    route = p.path(start)
    steps = wrap_angle(route[1:] - route[:-1])
    starts = torch.stack([route[0], route[0]])
    actions = torch.stack([steps, torch.zeros_like(steps)])
    fractured = fracture(sim, starts, actions)
    states, values, path = path_dataset(sim, fractured, gamma=0.9)
    k = steps.shape[0]
    reached = values[path == 0]
    # walking the optimal path back from the goal: 100, 100 γ, …, 100 γ^k
    expected = torch.tensor([100 * 0.9**i for i in range(k + 1)], dtype=torch.float64)
    torch.testing.assert_close(reached, expected)
    # the path that ends short: every state worth 0 by default (no way to the goal shown)
    assert bool((values[path == 1] == 0).all())
    assert bool((end_values(sim, fractured, gamma=0.9) == 0).all())
    # the thesis's rule: it ends at the distance rule's value, below the goal's, and walking
    # back from there makes its end the best state on it
    states, values, path = path_dataset(sim, fractured, gamma=0.9, end_rule="distance")
    torch.testing.assert_close(values[path == 0], expected)
    end = end_values(sim, fractured, gamma=0.9, rule="distance")
    distance = float(sim.distance(route[0]))
    assert float(end[1]) == pytest.approx(100 * 0.9 ** max(1, math.ceil(distance / tip_speed(sim))))
    assert float(values[path == 1][0]) == pytest.approx(float(end[1]))
    assert float(values[path == 1][0]) == float(values[path == 1].max()) > 0


def test_end_values_fall_with_the_final_distance(solved):
    sim, _ = solved
    q = sim.sample_free(64, torch.Generator().manual_seed(1), outside_goal=True)
    fractured = fracture(sim, q, torch.zeros(64, 1, 3, dtype=torch.float64))
    end = end_values(sim, fractured, rule="distance")
    order = fractured.next_distance.argsort()
    assert bool((end[order][1:] <= end[order][:-1]).all())
    assert bool((end < 100).all())
    with pytest.raises(ValueError, match="rule must be one of zero, distance"):
        end_values(sim, fractured, rule="fitness")


def test_collision_states_collide(solved):
    sim, _ = solved
    q = collision_states(sim, 50, torch.Generator().manual_seed(2))
    assert q.shape == (50, 3) and bool(sim.collides(q).all())
    assert collision_states(sim, 0).shape == (0, 3)


def test_straight_move_clear_is_the_simulators_continuous_collision(solved):
    sim, _ = solved
    g = torch.Generator().manual_seed(3)
    q = sim.sample_free(32, g)
    target = q[:, None] + (torch.rand(32, 8, 3, generator=g, dtype=torch.float64) * 2 - 1) * 0.6
    ok = straight_move_clear(sim)(torch.cat([q, torch.zeros(32, 2, dtype=q.dtype)], -1), target)
    expected = ~sim.advance(q[:, None].expand(32, 8, 3), target - q[:, None])[1]
    assert torch.equal(ok, expected)
    assert 0 < int(ok.sum()) < ok.numel()  # both kinds occur


def test_node_moves_are_the_clear_straight_moves_within_reach(solved):
    sim, _ = solved
    g = torch.Generator().manual_seed(5)
    near = sim.sample_free(40, g)
    q = torch.cat([near, wrap_angle(near[:20] + (torch.rand(20, 3, generator=g) - 0.5).double())])
    m = q.shape[0]
    state = torch.cat([q, torch.zeros(m, 2, dtype=q.dtype)], -1)
    source, target, steps = node_moves(sim, reach=2.0)(state)
    # every ordered pair, one by one: within reach, not itself, the straight move clear
    i, j = torch.cartesian_prod(torch.arange(m), torch.arange(m)).unbind(1)
    delta = wrap_angle(q[j] - q[i])
    far = delta.abs().amax(1) / sim.max_step
    within = (far <= 2.0) & (i != j)
    clear = torch.stack([~sim.advance(q[a : a + 1], delta[k : k + 1])[1][0]
                         for k, a in enumerate(i.tolist())])  # fmt: skip
    expected = (within & clear).nonzero().squeeze(1)
    assert torch.equal(source * m + target, (i * m + j)[expected])
    torch.testing.assert_close(steps, far[expected], rtol=1e-12, atol=0)
    assert 0 < expected.shape[0] < int(within.sum())  # some moves within reach collide
    with pytest.raises(ValueError, match="reach"):
        node_moves(sim, reach=-1.0)


@pytest.mark.parametrize("reach", [0.5, 2.0, 6.0])
def test_moves_within_are_every_pair_within_reach_to_the_bit(reach):
    from arm_env.control.critics import moves_within

    g = torch.Generator().manual_seed(6)
    q = (torch.rand(2500, 3, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    q[:40] = q[40:80] + 1e-3  # close pairs, and pairs across the wrap at ±π
    q[80:120, 0] = math.pi - 1e-3
    q[120:160, 0] = -math.pi + 1e-3
    step = 2 * math.pi / 40
    source, target, steps = moves_within(q, reach, step)
    # every ordered pair at once, as node_moves measured them before the search
    far = wrap_angle(q[None, :, 0] - q[:, None, 0]).abs()
    for j in range(1, 3):
        far = torch.maximum(far, wrap_angle(q[None, :, j] - q[:, None, j]).abs())
    far = far / step
    i, k = ((far <= reach) & (far > 0)).nonzero(as_tuple=True)
    assert i.numel() > 100
    assert torch.equal(source, i) and torch.equal(target, k) and torch.equal(steps, far[i, k])


def test_value_error_is_zero_for_the_exact_value_and_the_rms_for_zero(solved):
    sim, p = solved
    exact = value_error(p, lambda q: p.value(q))
    assert exact["value_rmse"] == 0.0 and exact["value_rmse_near_obstacles"] == 0.0
    zero = value_error(p, lambda q: torch.zeros(q.shape[0], dtype=q.dtype))
    states = p.grid_state((p.steps >= 0).nonzero())
    assert zero["value_rmse"] == pytest.approx(float(p.value(states).square().mean().sqrt()))
    assert 0 < zero["value_states_near_obstacles"] < zero["value_states"]


def test_value_slice_shows_both_values_on_labelled_axes(solved):
    _, p = solved
    guess, exact, angles = value_slice(p, lambda q: p.value(q))
    m = p.points_per_joint
    assert guess.shape == exact.shape == (m, m) and angles.shape == (m,)
    assert bool((np.diff(angles) > 0).all())  # the axes run in increasing angle
    np.testing.assert_array_equal(guess, exact)  # the exact value beside itself
    assert np.isnan(exact).any() and np.isfinite(exact).any()  # collisions shown apart
    zero, _, _ = value_slice(p, lambda q: torch.zeros(q.shape[0], dtype=q.dtype))
    assert np.nanmax(zero) == 0.0
    image = value_slice_image(p, lambda q: p.value(q))
    assert image.dtype == np.uint8 and image.shape[2] == 3
    assert image.shape[0] >= 400 and image.shape[1] >= 900  # room for axes and a colour bar
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # a colour scale, text, ticks


def test_the_exact_value_evaluator_reaches_the_goal_from_reachable_starts(solved):
    sim, p = solved
    n = sim.n_joints

    def terminal(state):
        q, goal = split_state(state, n)
        return sim.reached(q, goal)

    search = StateSearch(
        width=2 * sim.max_step,
        bound=sim.max_step,
        action_size=n,
        candidates=64,
        feasible=straight_move_clear(sim),
        terminal=terminal,
        difference=lambda t, s: wrap_angle(t - s),
        generator=torch.Generator().manual_seed(4),
    )
    controller = Mocca(plant=ArmPlant(sim), search=search, evaluator=lambda s: p.value(s[:, :n]))
    ev = evaluate(sim, controller.actor("search"), trials=40, horizon=40, plan=p)
    reachable = torch.isfinite(ev.optimal_steps)
    assert bool(reachable.all())
    assert bool(ev.reached.all())
    assert ev.summary()["planner_path_ratio"] < 1.5  # against the planner's own path


def test_the_search_of_the_step_box_shortens_the_exact_critics_paths(solved):
    # the step box (every joint at full step where the target is farther), its lattice of
    # steps among the candidates, candidates valued where the step ends, and the exact
    # value interpolated between grid states: together they go from 1.50× to 1.17× the lower
    # bound on this coarse arm (measured; interpolation and scoring the step carry it)
    from arm_env.control.critics import ArmCriticConfig, ExactValue, arm_controller

    sim, p = solved

    def ratio(**options):
        config = ArmCriticConfig(critic="exact", **options)
        critic = ExactValue(p, config.gamma, config.interpolate)
        controller = arm_controller(sim, critic, config, torch.Generator().manual_seed(4))
        ev = evaluate(sim, controller.act, trials=40, horizon=40, plan=p)
        assert bool(ev.reached.all())
        return ev.summary()["path_ratio"]

    best = dict(interpolate=True, step="box", score="step", lattice=True)
    shortest = ratio(**best)
    assert ratio() == shortest  # the defaults for the exact critic
    thesis = dict(interpolate=False, step="line", score="target", lattice=False)
    assert shortest < 1.25 and ratio(**thesis) > shortest + 0.2
    assert ratio(**{**best, "interpolate": False}) > shortest + 0.05
    assert ratio(**{**best, "score": "target"}) > shortest + 0.05
    # the box step's and the lattice's shares are within the spread of seeds on this arm
    # (40 trials, seeds 4–6: line 1.18–1.19 against 1.16–1.20; no lattice 1.15–1.20): their
    # mechanism is tested against a full check in tests/torchfuzzy/test_critics.py
