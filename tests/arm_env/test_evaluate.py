import math

import numpy as np
import pytest
import torch

from arm_env import ArmSim
from arm_env.control.episode import ArmEpisodes
from arm_env.control.plant import ArmPlant, arm_reward, plant_state
from arm_env.harness.evaluate import (
    evaluate,
    optimal_steps,
    planner_controller,
    planner_steps,
    replay_trajectories,
)
from arm_env.harness.report import histogram_image
from arm_env.planning.planner import plan
from torchfuzzy.control import Rewarder, rollout

# a coarse arm (20 grid points per joint) keeps the exact plan to seconds
STEP = math.pi / 10


@pytest.fixture(scope="module")
def solved():
    sim = ArmSim("wall", max_step=STEP, dtype=torch.float64)
    return sim, plan(sim)


def _still(state):
    return torch.zeros(state.shape[0], 3, dtype=state.dtype)


def test_a_controller_that_does_nothing_fails_where_it_starts(solved):
    sim, p = solved
    ev = evaluate(sim, _still, trials=12, horizon=4, plan=p)
    s = ev.summary()
    assert s["success_rate"] == 0.0 and s["mean_path_length"] == 0.0
    assert torch.equal(ev.final_distance, ev.start_distance)
    assert ev.steps.tolist() == [4] * 12
    assert torch.equal(ev.q[:, -1], ev.q[:, 0])


def test_the_planner_as_controller_takes_its_own_path_and_never_beats_the_bound(solved):
    sim, p = solved
    ev = evaluate(sim, planner_controller(p), trials=40, horizon=40, plan=p)
    reachable = torch.isfinite(ev.optimal_steps)
    assert bool(reachable.all())  # every free state on wall can reach the goal
    assert torch.equal(ev.reached, reachable)
    # the planner's path is a path the arm really takes: exactly its count, no more
    assert torch.equal(ev.steps[ev.reached].double(), ev.planner_steps[ev.reached])
    # … and the reference bounds it from below
    assert bool((ev.optimal_steps <= ev.planner_steps).all())
    s = ev.summary()
    assert s["success_rate"] == 1.0 and s["planner_path_ratio"] == 1.0
    assert s["path_ratio"] >= 1.0 and s["reachable_success_rate"] == 1.0


def test_both_references_are_finite_for_every_free_start(solved):
    # snapping a start to its nearest grid state can land in an obstacle; the planner's
    # path goes through a grid state the start can step to, the bound falls back to the
    # corners of the start's grid cell: both finite for every free start
    sim, p = solved
    q = sim.sample_free(300, torch.Generator().manual_seed(3), outside_goal=True)
    steps, bound = planner_steps(p, q), optimal_steps(p, q)
    assert bool(torch.isfinite(steps).all()) and bool((steps >= 1).all())
    assert bool(torch.isfinite(bound).all()) and bool((bound >= 1).all())
    assert bool((bound <= steps).all())


def test_batched_evaluation_equals_trials_one_by_one(solved):
    sim, p = solved
    controller = planner_controller(p)
    starts = sim.sample_free(6, torch.Generator().manual_seed(5), outside_goal=True)
    batched = evaluate(sim, controller, trials=6, horizon=12, starts=starts)
    for i in range(6):
        alone = evaluate(sim, controller, trials=1, horizon=12, starts=starts[i : i + 1])
        assert torch.equal(alone.q[0], batched.q[i])
        assert int(alone.steps) == int(batched.steps[i])
        assert bool(alone.reached) == bool(batched.reached[i])


def test_bad_controllers_and_arguments_get_clear_errors(solved):
    sim, _ = solved
    with pytest.raises(ValueError, match="trials must be >= 1, got 0"):
        evaluate(sim, _still, trials=0)
    with pytest.raises(ValueError, match=r"must return shape \(5, 3\)"):
        evaluate(sim, lambda s: torch.zeros(s.shape[0], 2, dtype=s.dtype), trials=5)

    def poisoned(state):
        action = torch.zeros(state.shape[0], 3, dtype=state.dtype)
        action[1, 0] = math.nan
        action[3, 2] = math.inf
        return action

    with pytest.raises(ValueError, match="not finite for trials 1, 3"):
        evaluate(sim, poisoned, trials=5)


def test_saved_trajectories_replay_under_the_rules(solved, tmp_path):
    sim, p = solved
    ev = evaluate(sim, planner_controller(p), trials=8, horizon=30)
    ev.save_trajectories(tmp_path / "t.pt", sim)
    replayed = replay_trajectories(tmp_path / "t.pt")
    assert replayed["success_rate"] == ev.summary()["success_rate"] == 1.0
    data = torch.load(tmp_path / "t.pt")
    data["reached"][0] = False  # a record that lies is caught
    torch.save(data, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="reached disagrees"):
        replay_trajectories(tmp_path / "bad.pt")
    data = torch.load(tmp_path / "t.pt")
    data["q"][0, 1] += 0.3  # a jump the arm did not make
    torch.save(data, tmp_path / "jump.pt")
    with pytest.raises(ValueError, match="trial 0"):
        replay_trajectories(tmp_path / "jump.pt")
    picture = histogram_image(ev)
    assert picture.dtype == np.uint8 and picture.shape[2] == 3 and picture.shape[0] >= 300


def test_episodes_terminate_and_truncate_and_the_plant_agrees_with_the_simulator():
    sim = ArmSim("wall", dtype=torch.float64)
    episodes = ArmEpisodes(sim, horizon=3)
    state = episodes.reset(4, torch.Generator().manual_seed(0))
    assert not bool(sim.reached(state.q).any()) and not bool(sim.collides(state.q).any())
    action = torch.full((4, 3), 0.05, dtype=torch.float64)
    for t in range(3):
        state, out = episodes.step(state, action)
        assert out.truncated.tolist() == [t == 2] * 4 or bool(out.terminated.any())
    # the observation of Table 1.1 equals observe() of the new state
    torch.testing.assert_close(out.observation, episodes.observe(state))
    # the plant is the same step
    plant = ArmPlant(sim)
    start = episodes.reset(4, torch.Generator().manual_seed(1))
    done = rollout(lambda s: action, plant, plant_state(start), 3, Rewarder(arm_reward(sim)))
    q = start.q
    for t in range(3):
        q = sim.step(q, action).q
        assert torch.equal(done.next_state[t, :, :3], q)
    assert done.reward.shape == (3, 4) and bool(torch.isfinite(done.reward).all())
    with pytest.raises(ValueError, match=r"horizon \(an int, or None for no limit\) must be >= 1"):
        ArmEpisodes(sim, horizon=0)
    with pytest.raises(ValueError, match="goal cells must lie on"):
        episodes.reset(2, goal=torch.tensor([[50, 1]]))


def test_sample_free_of_zero_states_is_empty():
    assert ArmSim("wall").sample_free(0).shape == (0, 3)


def test_the_step_breakdown_finds_the_steps_lost(solved):
    from arm_env.harness.breakdown import step_breakdown

    sim, p = solved
    starts = sim.sample_free(20, torch.Generator().manual_seed(7), outside_goal=True)
    optimal = evaluate(sim, planner_controller(p), 20, 40, starts=starts, plan=p)
    accounts = step_breakdown(p, optimal)
    assert accounts["lost"] == 0 and accounts["optimal_share"] == 1.0
    assert accounts["steps"] == accounts["planner"]
    planner = planner_controller(p)

    def dawdle(state):  # half a step where the planner steps, every third call
        dawdle.calls += 1
        return planner(state) * (0.5 if dawdle.calls % 3 == 1 else 1.0)

    dawdle.calls = 0
    slow = step_breakdown(p, evaluate(sim, dawdle, 20, 40, starts=starts, plan=p))
    assert slow["lost"] > 0 and slow["optimal_share"] < 1.0
    assert slow["lost"] == pytest.approx(slow["flat"] + slow["back"])
    assert slow["steps"] > accounts["steps"]


def test_the_charts_have_axes_ticks_and_labels():
    from matplotlib.figure import Figure

    from arm_env.pictures import charts

    drawn = {}
    real = charts.figure_array

    def keep(figure: Figure):
        drawn["figure"] = figure
        return real(figure)

    charts.figure_array = keep
    try:
        charts.histogram_chart(np.array([3, 0, 5, 1]), np.linspace(0, 2, 5), "t", "distance")
        axes = drawn["figure"].axes[0]
        assert axes.get_xlabel() == "distance" and axes.get_ylabel() == "count"
        assert len(axes.get_xticks()) >= 4 and len(axes.get_yticks()) >= 4
        maps = {"a": np.eye(3), "b": np.full((3, 3), np.nan)}
        charts.value_maps_chart(maps, (0, 1, 0, 1), 1.0, "q1", "q2", "v")
        figure = drawn["figure"]
        assert len(figure.axes) == 3  # two maps and the colour bar
        assert figure.axes[2].get_ylabel() == "value"
        charts.line_chart([1, 2, 3], {"train": [3, 2, 1], "test": [4, 3, 3]}, "", "σ", "RMSE")
        axes = drawn["figure"].axes[0]
        assert [t.get_text() for t in axes.get_legend().get_texts()] == ["train", "test"]
    finally:
        charts.figure_array = real
    with pytest.raises(ValueError, match="edges must have 3 entries"):
        charts.histogram_chart(np.array([1, 2]), np.array([0.0, 1.0]))


def test_random_goals_are_judged_against_each_goals_own_plan():
    """evaluate(goals="random"): each trial its own goal cell, drawn first from the
    harness's stream; against the planner's grid, the reference is each goal's: the
    planner's own controller for each goal reaches the goal from every start it calls
    reachable, in the steps it counts; without a grid the figures are left out."""
    from arm_env.planning.planner import plan_grid

    sim = ArmSim("wall", max_step=STEP, dtype=torch.float64)
    grid = plan_grid(sim)
    plans = {}

    def each_goals_planner(state):
        goals = state[:, 3:].round().long()
        out = torch.zeros(state.shape[0], 3, dtype=state.dtype)
        for goal in torch.unique(goals, dim=0):
            rows = (goals == goal).all(1)
            key = tuple(goal.tolist())
            plans.setdefault(key, grid.solve(goal))
            out[rows] = planner_controller(plans[key])(state[rows])
        return out

    g = torch.Generator().manual_seed(4)
    ev = evaluate(sim, each_goals_planner, 8, 40, g, plan=grid, goals="random")
    assert ev.goal_kind == "random" and len({tuple(c) for c in ev.goal.tolist()}) > 4
    again = torch.Generator().manual_seed(4)
    assert torch.equal(ev.goal, sim.sample_goals(8, again))  # drawn first, then the starts
    s = ev.summary()
    assert s["reachable_fraction"] > 0.5
    assert s["reachable_success_rate"] == 1.0 and s["planner_path_ratio"] == 1.0
    reachable = torch.isfinite(ev.optimal_steps)
    assert torch.equal(ev.steps[reachable].double(), ev.planner_steps[reachable])
    plain = evaluate(sim, _still, 4, 2, torch.Generator().manual_seed(4), goals="random")
    assert math.isnan(plain.summary()["path_ratio"])
    with pytest.raises(ValueError, match="'random' or None"):
        evaluate(sim, _still, 4, 2, goals="every")
