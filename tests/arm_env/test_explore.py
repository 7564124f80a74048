import math

import pytest
import torch

from arm_env import ArmSim
from arm_env.exploration.dataset import DatasetError
from arm_env.exploration.explore import (
    Fractured,
    default_ga,
    effort,
    explore_global,
    explore_local,
    fitness_value,
    fracture,
    load_exploration,
    save_dataset,
)
from arm_env.world import ccd
from arm_env.world.motion import execute, move
from torchfuzzy.control import Paths


def test_effort_and_fitness_by_hand():
    # genes g_ij: action j (1..3) of joint i (1..3), action-major
    genes = torch.tensor([0.1, -0.2, 0.3, 0.0, 0.5, 0.0, -1.0, 0.0, 0.25])
    # eq 7.1: Σ (4 - i) · j · |g_ij|
    expected = (3 * 0.1 + 2 * 0.2 + 1 * 0.3) * 1 + (2 * 0.5) * 2 + (3 * 1.0 + 1 * 0.25) * 3
    assert float(effort(genes, 3)) == pytest.approx(expected)
    assert float(fitness_value(torch.tensor(expected), torch.tensor(0.5))) == pytest.approx(
        1 / (expected + 8 * 0.25)
    )


def test_execute_moves_each_action_in_turn():
    sim = ArmSim("open", dtype=torch.float64)
    q0 = torch.tensor([0.1, 0.2, -0.3], dtype=torch.float64)
    actions = torch.tensor([[0.5, 0, 0], [0, -1.0, 0], [0, 0, 2.0]], dtype=torch.float64)
    states, blocked = execute(sim, q0, actions)
    torch.testing.assert_close(states[-1], q0 + actions.sum(0))
    assert not bool(blocked.any())


def test_execute_equals_three_sequential_moves_on_wall():
    sim = ArmSim("wall", dtype=torch.float64)
    g = torch.Generator().manual_seed(7)
    starts = sim.sample_free(200, g)
    actions = (torch.rand(200, 3, 3, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    states, blocked = execute(sim, starts, actions)
    q = starts
    for j in range(3):  # every intermediate state and blocked flag
        q, stopped = move(sim, q, actions[:, j])
        assert torch.equal(states[:, j], q) and torch.equal(blocked[:, j], stopped)
    # one straight move to the summed target is a different motion
    straight, _ = move(sim, starts, actions.sum(1))
    assert int((straight != states[:, -1]).any(-1).sum()) > 50
    assert 20 < int(blocked.any(-1).sum()) < 180


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fracturing_reproduces_every_solution_exactly(dtype):
    sim = ArmSim("wall", dtype=dtype)
    g = torch.Generator().manual_seed(0)
    starts = sim.sample_free(300, g)
    actions = (torch.rand(300, 3, 3, generator=g, dtype=dtype) * 2 - 1) * math.pi
    states, blocked = execute(sim, starts, actions)
    parts = fracture(sim, starts, actions)
    # blocked or not, each path ends where the solution ends, bit for bit, and agrees on
    # reaching the goal
    ends = torch.stack([p[-1] for p in parts.sequences()])
    assert torch.equal(ends, states[:, -1])
    assert torch.equal(parts.transitions.terminated[parts.ends], sim.reached(states[:, -1]))
    assert int(blocked.any(-1).sum()) > 100  # contacts are part of the test
    # a step is blocked only on paths whose solution was
    assert not bool(parts.blocked[~blocked.any(-1)[parts.path]].any())
    # every step is at most max_step per joint, and steps chain into paths
    assert float(parts.action.abs().max()) <= sim.max_step
    expected_steps = torch.ceil(actions.abs().amax(-1) / sim.max_step * (1 - 1e-6)).sum(-1)
    torch.testing.assert_close(parts.lengths, expected_steps.long())
    same_path = parts.path[1:] == parts.path[:-1]
    assert torch.equal(parts.state[1:][same_path], parts.next_state[:-1][same_path])
    assert torch.equal(parts.distance[1:][same_path], parts.next_distance[:-1][same_path])


def test_global_exploration_reaches_the_goal_from_easy_and_detour_starts():
    sim = ArmSim("wall")
    g = torch.Generator().manual_seed(3)
    starts = sim.sample_free(12, g, outside_goal=True)
    ga = default_ga(sim, trials=1, max_generations=80)
    solutions = explore_global(sim, starts, ga, g)
    assert solutions.actions.shape == (12, 3, 3)
    assert float(solutions.reached.float().mean()) >= 0.75
    final, _ = execute(sim, starts, solutions.actions)
    torch.testing.assert_close(sim.distance(final[:, -1]), solutions.distance)
    fit = fitness_value(effort(solutions.actions.reshape(12, 9), 3), solutions.distance)
    torch.testing.assert_close(fit, solutions.fitness, rtol=1e-5, atol=0)


def test_local_exploration_moves_the_tip_to_the_target():
    sim = ArmSim("open")
    g = torch.Generator().manual_seed(4)
    starts = sim.sample_free(10, g)
    targets = sim.forward_kinematics(starts + 0.3)[:, -1]  # one action away
    solutions = explore_local(sim, starts, targets, default_ga(sim, 1, trials=1), g)
    assert solutions.actions.shape == (10, 1, 3)
    assert float(solutions.distance.max()) < 0.5 and bool(solutions.reached.all())


def test_dataset_round_trip_and_provenance_checks(tmp_path):
    sim = ArmSim("wall")
    g = torch.Generator().manual_seed(5)
    starts = sim.sample_free(4, g, outside_goal=True)
    ga = default_ga(sim, trials=1, max_generations=10)
    solutions = explore_global(sim, starts, ga, g)
    steps = fracture(sim, solutions.starts, solutions.actions)
    path = save_dataset(tmp_path / "run.pt", sim, solutions, steps, ga, seed=5, kind="global")
    exploration = load_exploration(path, sim)
    torch.testing.assert_close(exploration.solutions.actions, solutions.actions)
    prov = exploration.provenance
    assert prov.map_text == sim.map.to_text() and prov.seed == 5 and prov.kind == "global"
    assert prov.ga["population"] == 100 and "torchfuzzy" in prov.versions
    # the records come back field by field, typed
    fractured = exploration.fractured
    assert isinstance(fractured, Fractured) and isinstance(fractured, Paths)
    expected = fracture(sim, solutions.starts, solutions.actions)
    assert torch.equal(fractured.next_state, expected.next_state)
    assert torch.equal(fractured.transitions.truncated, expected.transitions.truncated)
    assert torch.equal(fractured.lengths, expected.lengths)
    assert torch.equal(exploration.solutions.trial_actions, solutions.trial_actions)
    with pytest.raises(DatasetError, match="maps differ"):
        load_exploration(path, ArmSim("open"))
    with pytest.raises(DatasetError, match="lengths"):
        load_exploration(path, ArmSim("wall", lengths=(3.0, 3.0, 2.0)))
    (tmp_path / "junk.pt").write_bytes(b"not a dataset")
    with pytest.raises(DatasetError, match="junk.pt is not a readable"):
        load_exploration(tmp_path / "junk.pt", sim)
    old = torch.load(path)
    old["format"] = "arm_env.exploration/1"
    torch.save(old, tmp_path / "old.pt")
    with pytest.raises(DatasetError, match="format 'arm_env.exploration/1'"):
        load_exploration(tmp_path / "old.pt", sim)
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(DatasetError, match="not an arm_env exploration dataset"):
        load_exploration(tmp_path / "other.pt", sim)
    # malformed records and provenance are refused by name, not with a KeyError
    ragged = torch.load(path)
    ragged["fractured"]["blocked"] = ragged["fractured"]["blocked"][:-1]
    torch.save(ragged, tmp_path / "ragged.pt")
    with pytest.raises(DatasetError, match=r"ragged.pt: its records are malformed.*blocked"):
        load_exploration(tmp_path / "ragged.pt", sim)
    bare = torch.load(path)
    del bare["provenance"]["lengths"]
    torch.save(bare, tmp_path / "bare.pt")
    with pytest.raises(DatasetError, match="bare.pt: its provenance is malformed"):
        load_exploration(tmp_path / "bare.pt", sim)


def test_move_from_a_colliding_start_stays_and_is_blocked():
    sim = ArmSim("wall")
    q = torch.tensor([[math.pi / 2, 0.0, 0.0], [0.0, 0.0, 0.0]])  # the first crosses the wall
    assert sim.collides(q).tolist() == [True, False]
    moved, blocked = move(sim, q, torch.full_like(q, 0.1))
    assert blocked.tolist() == [True, False]
    torch.testing.assert_close(moved[0], q[0])


def test_move_rejects_a_motion_too_long():
    sim = ArmSim("open")
    with pytest.raises(ValueError, match="an action is too large"):
        move(sim, torch.zeros(1, 3), torch.full((1, 3), 1e7))
    with pytest.raises(ValueError, match="last dimension 3"):
        move(sim, torch.zeros(1, 2), torch.zeros(1, 2))


def test_move_stops_at_the_map_edge():
    # a 10-cell arm on the 20 × 20 open map reaches the edge (x = ±10) when straight
    sim = ArmSim("open", lengths=(3.0, 3.0, 4.0), dtype=torch.float64)
    start = torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, -0.5], [math.pi / 2, 0.0, 0.4]])
    start = start.double()
    moved, blocked = move(sim, start, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))
    # the first sweeps through straight (x = 10): it stops at the edge; the second turns
    # away from it; the third points up (y = 10 is the edge too) and turns through it
    assert blocked.tolist() == [True, False, True]
    tip = sim.forward_kinematics(moved)[:, -1]
    tolerance = sim.params.contact_tolerance
    assert tolerance / 2 - 1e-9 <= 10 - float(tip[0, 0]) <= tolerance + 1e-9
    assert 10 - float(tip[2, 1]) <= tolerance + 1e-9
    torch.testing.assert_close(moved[1], start[1] + torch.tensor([0.0, 0.0, -1.0]).double())
    assert not bool(sim.collides(moved).any())


def _counting_measurements(sim):
    calls = []
    measure = sim.ccd._measure

    def counted(q, dq):
        calls.append(q.shape[1])
        return measure(q, dq)

    sim.ccd._measure = counted
    return calls


def test_move_coasts_through_clear_steps_and_ends_a_repeating_stop():
    # three cells from the wall, a sweep of 20 control steps needs far fewer measurements
    # than steps (coasting: 6 here, 20 without) and ends where the 20 steps end; one that
    # stops where it begins is done in one round of measurements (counted on the eager
    # backend, whose measurements are Python calls)
    sim = ArmSim("wall", dtype=torch.float64, backend="eager")
    calls = _counting_measurements(sim)
    q = torch.tensor([[-math.pi / 2, 0.3, -0.3]], dtype=torch.float64)
    sweep = torch.tensor([[0.0, 20 * sim.max_step, 0.0]], dtype=torch.float64)
    moved, blocked = move(sim, q, sweep)
    assert not bool(blocked) and len(calls) < 10
    stepped = q
    for _ in range(20):
        stepped = sim.step(stepped, sweep / 20).q
    assert torch.equal(moved, stepped)
    calls.clear()
    stuck = torch.tensor([[math.pi / 2, 0.0, 0.0]], dtype=torch.float64)  # crosses the wall
    moved, blocked = move(sim, stuck, torch.full_like(stuck, 20 * sim.max_step))
    assert bool(blocked) and torch.equal(moved, stuck) and len(calls) <= ccd.ROUND


def test_fractured_transitions_mark_goal_and_path_ends():
    sim = ArmSim("wall")
    starts = sim.sample_free(3, torch.Generator().manual_seed(2), outside_goal=True)
    actions = torch.full((3, 2, 3), 0.2)
    parts = fracture(sim, starts, actions)
    t = parts.transitions
    last = torch.cumsum(parts.lengths, 0) - 1
    # a path's last step is terminated (the goal) or truncated (short of it), no other step
    ends = torch.zeros_like(t.terminated)
    ends[last] = True
    assert torch.equal(t.truncated, ends & ~t.terminated)
    assert bool(t.alive.all()) and t.batch_size == int(parts.lengths.sum())
    # the reward is the simulator's for that step
    torch.testing.assert_close(t.reward, sim.step(t.state, t.action).reward)
