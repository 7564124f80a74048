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


def test_an_arm_of_five_segments_is_judged_against_ompl(tmp_path):
    """--segments 5: the joint grid is refused by its size, the harness's reference is OMPL's
    executed plans (reachability, the planner path ratio; no lower bound), and the trials
    replay against the summary."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from arm_env.planning.planner import grid_bytes, grid_fits, plan_grid

    sim = ArmSim("wall", lengths=(1.8,) * 5)
    assert not grid_fits(sim) and grid_bytes(sim) == 80**5 * (5**5 - 1)
    with pytest.raises(ValueError, match="out of reach for 5 joints"):
        plan_grid(sim)
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(
        [sys.executable, "train/evaluator_control.py", "--quick", "--segments", "5",
         "--trials", "8", "--logdir", str(tmp_path / "run"), "--summary-json",
         str(tmp_path / "s.json"), "--save-trajectories", str(tmp_path / "t.pt")],
        cwd=root, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "OMPL's plans per start" in done.stdout
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["reference"] == "ompl" and summary["reachable_fraction"] > 0.5
    assert summary["planner_path_ratio"] > 0 and summary["path_ratio"] != summary["path_ratio"]
    data = torch.load(tmp_path / "t.pt", weights_only=True)
    assert data["q"].shape[2] == 5 and len(data["settings"]["lengths"]) == 5
    replayed = replay_trajectories(tmp_path / "t.pt", summary=summary)
    assert replayed["success_rate"] == summary["success_rate"]
