"""OMPL as the competitor and reference: its plans are made under the simulator's rules
(states by ArmSim.collides, motions by the control steps the simulator executes), so the
harness's trials of its controller replay, and no executed path is shorter than the
planner's lower bound."""

import pytest
import torch

pytest.importorskip("ompl", reason="the [ompl] extra (OMPL 2.0.1 wheels for Python 3.11)")

from arm_env import ArmSim, evaluate  # noqa: E402
from arm_env.harness.evaluate import harness_generator  # noqa: E402
from arm_env.harness.ompl_planner import OmplPlanner, ompl_controller  # noqa: E402
from arm_env.harness.replay import replay_trajectories  # noqa: E402
from arm_env.planning.planner import cached_plan  # noqa: E402


def test_ompl_plans_replay_and_never_beat_the_lower_bound(tmp_path):
    sim = ArmSim("wall")
    planner = OmplPlanner(sim, time_limit=1.0, simplify=0.2, seed=0)
    start = sim.sample_free(1, torch.Generator().manual_seed(5), outside_goal=True)[0]
    states, actions = planner.control_path(start)
    assert bool(sim.reached(states[-1:])[0]) and not bool(sim.reached(states[:-1]).any())
    assert float(actions.abs().max()) <= sim.max_step * (1 + 1e-6)
    assert not bool(sim.blocked(states[:-1], actions).any())  # every step one the arm makes
    control, figures = ompl_controller(planner)
    ev = evaluate(sim, control, 12, 50, harness_generator(0), plan=cached_plan(sim))
    s = ev.summary()
    assert figures["planned"] == 12 and figures["solved"] == 12 and s["success_rate"] == 1.0
    assert s["path_ratio"] >= 1.0  # the reference is a lower bound for a planner too
    path = ev.save_trajectories(tmp_path / "ompl.pt", sim)
    assert replay_trajectories(path)["success_rate"] == 1.0


def test_ompl_settings_are_checked():
    sim = ArmSim("wall")
    with pytest.raises(ValueError, match="unknown planner 'rrt-star'"):
        OmplPlanner(sim, planner="rrt-star")
    with pytest.raises(ValueError, match="time_limit must be > 0"):
        OmplPlanner(sim, time_limit=0)
