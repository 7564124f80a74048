import math

import pytest
import torch

from arm_env import ArmSim
from arm_env.explore import (
    default_ga,
    effort,
    execute,
    explore_global,
    explore_local,
    fitness_value,
    fracture,
    load_dataset,
    save_dataset,
)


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


def test_fracturing_reproduces_the_unfractured_end_state_without_collisions():
    sim = ArmSim("wall", dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    starts = sim.sample_free(64, g)
    actions = (torch.rand(64, 3, 3, generator=g, dtype=torch.float64) * 2 - 1) * 0.8
    states, blocked = execute(sim, starts, actions)
    parts = fracture(sim, starts, actions)
    free = ~blocked.any(-1) & ~torch.zeros(64, dtype=torch.bool)
    ends = torch.stack([p[-1] for p in parts.paths()])
    torch.testing.assert_close(ends[free], states[free, -1], atol=1e-9, rtol=0)
    assert int(free.sum()) > 20
    # every step is at most max_step per joint, and steps chain into paths
    assert float(parts.action.abs().max()) <= sim.max_step + 1e-12
    expected_steps = torch.ceil(actions.abs().amax(-1) / sim.max_step * (1 - 1e-6)).sum(-1)
    torch.testing.assert_close(parts.lengths, expected_steps.long())
    same_path = parts.path[1:] == parts.path[:-1]
    torch.testing.assert_close(parts.state[1:][same_path], parts.next_state[:-1][same_path])
    torch.testing.assert_close(parts.distance[1:][same_path], parts.next_distance[:-1][same_path])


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
    path = save_dataset(tmp_path / "run.pt", sim, solutions, ga, seed=5, kind="global")
    data = load_dataset(path, sim)
    torch.testing.assert_close(data["actions"], solutions.actions)
    prov = data["provenance"]
    assert prov["map_text"] == sim.map.to_text() and prov["seed"] == 5
    assert prov["ga"]["population"] == 100 and "torchfuzzy" in prov["versions"]
    assert data["fractured"]["state"].shape[1] == 3
    with pytest.raises(ValueError, match="maps differ"):
        load_dataset(path, ArmSim("open"))
    with pytest.raises(ValueError, match="lengths"):
        load_dataset(path, ArmSim("wall", lengths=(3.0, 3.0, 2.0)))
    (tmp_path / "junk.pt").write_bytes(b"not a dataset")
    with pytest.raises(Exception):  # noqa: B017 - torch's own unpickling error
        load_dataset(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an arm_env exploration dataset"):
        load_dataset(tmp_path / "other.pt")


@pytest.mark.parametrize("method", ["rectangles", "window"])
@pytest.mark.parametrize("work", [1, 1 << 10, 1 << 16])
def test_move_equals_checking_every_substep(method, work):
    sim = ArmSim("wall", dtype=torch.float64, collision=method)
    g = torch.Generator().manual_seed(6)
    q = sim.sample_free(300, g)
    dq = (torch.rand(300, 3, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    dq[:10] = 0.0  # no motion
    moved, blocked = sim.move(q, dq, work=work)
    reach = torch.tensor([9.0, 6.0, 3.0], dtype=torch.float64)
    count = torch.ceil((dq.abs() * reach).sum(-1) / 0.25).long().clamp_min(1)
    for i in range(300):  # the plain sweep: every sub-step checked
        fractions = torch.arange(1, int(count[i]) + 1, dtype=torch.float64) / int(count[i])
        configs = q[i] + dq[i] * fractions[:, None]
        hits = sim.collides(configs)
        stop = int(hits.long().argmax()) if bool(hits.any()) else len(fractions)
        expected = q[i] + dq[i] * (fractions[stop - 1] if stop > 0 else 0.0)
        assert bool(blocked[i]) == bool(hits.any())
        torch.testing.assert_close(
            moved[i], torch.remainder(expected + math.pi, 2 * math.pi) - math.pi
        )
    assert 50 < int(blocked.sum()) < 250


def test_move_from_a_colliding_start_stays_and_is_blocked():
    sim = ArmSim("wall")
    q = torch.tensor([[math.pi / 2, 0.0, 0.0], [0.0, 0.0, 0.0]])  # the first crosses the wall
    assert sim.collides(q).tolist() == [True, False]
    moved, blocked = sim.move(q, torch.full_like(q, 0.1))
    assert blocked.tolist() == [True, False]
    torch.testing.assert_close(moved[0], q[0])


def test_move_rejects_a_motion_too_long_to_index():
    sim = ArmSim("open")
    with pytest.raises(ValueError, match="dq is too large"):
        sim.move(torch.zeros(1, 3), torch.full((1, 3), 1e7))
    with pytest.raises(ValueError, match="last dimension 3"):
        sim.move(torch.zeros(1, 2), torch.zeros(1, 2))


def test_compiled_move_and_distance_agree_with_eager():
    eager, compiled = ArmSim("wall"), ArmSim("wall", compile=True)
    g = torch.Generator().manual_seed(3)
    q = eager.sample_free(4000, g)
    dq = (torch.rand(4000, 3, generator=g) * 2 - 1) * math.pi
    a, blocked_a = eager.move(q, dq)
    b, blocked_b = compiled.move(q, dq)
    # the compiled kernel's own sin/cos can flip a verdict within rounding of a contact
    same = (blocked_a == blocked_b) & torch.isclose(a, b, atol=1e-5).all(-1)
    assert float(same.float().mean()) >= 0.99
    assert 0.3 < float(blocked_b.float().mean()) < 0.8
    torch.testing.assert_close(compiled.distance(a), eager.distance(a), rtol=1e-5, atol=1e-4)
    # one arm at a time (run as two copies) and one state
    alone = [compiled.move(q[i : i + 1], dq[i : i + 1]) for i in range(20)]
    agree = [
        bool(m[1] == blocked_a[i]) and torch.allclose(m[0][0], a[i], atol=1e-5)
        for i, m in enumerate(alone)
    ]
    assert sum(agree) >= 19 and alone[0][0].shape == (1, 3) and alone[0][1].shape == (1,)
    moved, stopped = compiled.move(q[0], dq[0])
    assert moved.shape == (3,) and stopped.shape == ()
    assert compiled.distance(q[0]).shape == ()


def test_a_failing_compiler_falls_back_to_eager(monkeypatch):
    def broken_compile(fn, **_):
        def run(*args):
            raise torch._dynamo.exc.BackendCompilerFailed(fn, RuntimeError("no compiler"), None)

        return run

    monkeypatch.setattr(torch, "compile", broken_compile)
    sim = ArmSim("wall", compile=True)
    g = torch.Generator().manual_seed(4)
    q = sim.sample_free(50, g)
    dq = (torch.rand(50, 3, generator=g) * 2 - 1) * math.pi
    with pytest.warns(RuntimeWarning, match="running it eagerly"):
        moved, blocked = sim.move(q, dq)
    expected = ArmSim("wall").move(q, dq)
    assert torch.equal(moved, expected[0]) and torch.equal(blocked, expected[1])
