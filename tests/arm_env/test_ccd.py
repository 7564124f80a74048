"""The two backends of continuous collision (arm_env.world.ccd) give the same motions."""

import math
import sys

import pytest
import torch

from arm_env import ArmSim, from_text, random_map
from arm_env.world.ccd import BACKENDS
from arm_env.world.motion import execute

PI = math.pi


def _pair(grid, **kwargs):
    sims = [ArmSim(grid, dtype=torch.float64, backend=b, **kwargs) for b in ("compiled", "eager")]
    assert [s.ccd.backend for s in sims] == ["compiled", "eager"]
    return sims


def _motions(sim, g, arms):
    """Starts and single steps of every kind: free starts with steps of up to 1.5 max_step
    (clipped), the contacts those reach pushed again in random directions (starts at
    contact, moves that graze or slide along an obstacle), tiny moves from contact, and
    non-finite actions and states."""
    q = sim.sample_free(arms, g)
    dq = (torch.rand(q.shape, generator=g, dtype=q.dtype) * 2 - 1) * sim.max_step * 1.5
    first = sim.step(q, dq)
    contact = first.q[first.blocked]
    k = contact.shape[0]
    push = (torch.rand(k, 3, generator=g, dtype=q.dtype) * 2 - 1) * sim.max_step
    tiny = (torch.rand(k, 3, generator=g, dtype=q.dtype) * 2 - 1) * 1e-4
    bad = dq[: arms // 20].clone()
    bad[::3, 0], bad[1::3, 1], bad[2::3, 2] = math.nan, math.inf, -math.inf
    bad_q = q[: arms // 50].clone()
    bad_q[:, 1] = math.nan
    starts = torch.cat([q, contact, contact, q[: arms // 20], bad_q])
    steps = torch.cat([dq, push, tiny, bad, dq[: arms // 50]])
    return starts, steps, k


@pytest.mark.parametrize(
    "grid, method",
    [("wall", "auto"), ("open", "auto"), ("random", "rectangles"), ("random", "window")],
)
def test_compiled_steps_equal_eager_ones(grid, method):
    # 75,000 motions over the four cases; with the 24,000 long ones below and the rest of
    # this file, over 10^5 in float64
    arms = 20_000
    if grid == "random":
        grid, arms = random_map(20, 20, density=0.15, walls=3, seed=3), 10_000
    compiled, eager = _pair(grid, collision=method)
    g = torch.Generator().manual_seed(0)
    q, dq, contacts = _motions(eager, g, arms)
    a, b = compiled.step(q, dq), eager.step(q, dq)
    assert torch.equal(a.blocked, b.blocked)
    assert torch.equal(a.reached, b.reached)
    finite = torch.isfinite(q).all(-1)
    for name in ("q", "points", "distance", "effort", "reward"):
        x, y = getattr(a, name)[finite], getattr(b, name)[finite]
        torch.testing.assert_close(x, y, atol=1e-9, rtol=0, msg=name)
    assert torch.equal(a.q[~finite].isnan(), b.q[~finite].isnan())
    if grid != "open":
        assert contacts > 1000 and int(a.blocked.sum()) > 2 * contacts
    # the collision rule alone, and the clearance
    assert torch.equal(compiled.blocked(q, dq), b.blocked)
    torch.testing.assert_close(compiled.clearance(q[:5000]), eager.clearance(q[:5000]))


@pytest.mark.parametrize("grid", ["wall", "random"])
def test_compiled_long_motions_equal_eager_ones(grid):
    # several actions of up to π per joint, each many control steps (coasting, contacts
    # mid-motion, steps that stop where they begin)
    if grid == "random":
        grid = random_map(16, 20, density=0.08, walls=2, seed=5)
    compiled, eager = _pair(grid)
    g = torch.Generator().manual_seed(1)
    q = eager.sample_free(4000, g)
    actions = (torch.rand(4000, 3, 3, generator=g, dtype=torch.float64) * 2 - 1) * PI
    actions[:100, 1, 0] = math.nan
    (end_a, stop_a), (end_b, stop_b) = execute(compiled, q, actions), execute(eager, q, actions)
    assert torch.equal(stop_a, stop_b)
    assert int(stop_a.sum()) > 1000 and int((~stop_a).sum()) > 300  # both outcomes
    torch.testing.assert_close(end_a, end_b, atol=1e-9, rtol=0)


def test_compiled_steps_with_per_arm_goals_equal_eager_ones():
    compiled, eager = _pair("wall")
    g = torch.Generator().manual_seed(2)
    q = eager.sample_free(500, g)
    dq = (torch.rand(q.shape, generator=g, dtype=torch.float64) * 2 - 1) * eager.max_step
    goals = torch.stack([torch.randint(0, 20, (500,), generator=g) for _ in range(2)], -1)
    a, b = compiled.step(q, dq, goals), eager.step(q, dq, goals)
    assert torch.equal(a.blocked, b.blocked) and torch.equal(a.reached, b.reached)
    torch.testing.assert_close(a.distance, b.distance, atol=1e-9, rtol=0)
    # batch shapes of any rank, one goal broadcast over them
    one = compiled.step(q.reshape(5, 100, 3), dq.reshape(5, 100, 3), torch.tensor([10, 3]))
    torch.testing.assert_close(one.q.reshape(500, 3), a.q, atol=0, rtol=0)
    assert one.points.shape == (5, 100, 4, 2) and one.reward.shape == (5, 100)


@pytest.mark.parametrize("grid", ["wall", "random"])
def test_compiled_float32_agrees_with_eager_float32_to_its_rounding(grid):
    # in float32 the eager backend measures in float32, the compiled one in float64 (ends
    # rounded to float32): measured on 10^5 random steps, free ends agree to 4.8e-7 rad
    # (two float32 ulps of π) and 1 to 3 of 10^5 blocked flags differ (a graze within
    # float32 rounding of the contact tolerance)
    if grid == "random":
        grid = random_map(20, 20, density=0.15, walls=3, seed=3)
    compiled, eager = (ArmSim(grid, backend=b) for b in ("compiled", "eager"))
    g = torch.Generator().manual_seed(0)
    q = eager.sample_free(20_000, g)
    dq = (torch.rand(q.shape, generator=g) * 2 - 1) * eager.max_step * 1.5
    a, b = compiled.step(q, dq), eager.step(q, dq)
    assert a.q.dtype == torch.float32 and int(b.blocked.sum()) > 1000
    assert int((a.blocked != b.blocked).sum()) <= 5
    free = ~a.blocked & ~b.blocked
    assert float((a.q - b.q)[free].abs().max()) <= 1e-6


def test_backend_choice_and_fallback(monkeypatch):
    with pytest.raises(ValueError, match=r"unknown simulator backend 'numba'.*'eager'"):
        ArmSim("wall", backend="numba")
    assert set(BACKENDS) == {"auto", "eager", "compiled"}
    assert ArmSim("wall").ccd.backend == "compiled"  # auto, on the CPU with numba
    # without the kernel module auto falls back to eager with one warning; compiled refuses
    monkeypatch.setitem(sys.modules, "arm_env.world._ccd_kernel", None)
    with pytest.warns(RuntimeWarning, match="compiled simulator backend is unavailable"):
        sim = ArmSim("wall")
    assert sim.ccd.backend == "eager" and sim.ccd.compiled is None
    with pytest.raises(RuntimeError, match="compiled simulator backend is unavailable"):
        ArmSim("wall", backend="compiled")


def test_a_map_without_obstacles_or_with_its_edge_in_reach():
    # the edge is the only obstacle: long arms reach it, every joint measured against it
    grid = from_text("......\n......\n..G...\n......\n", require_goal=True)
    compiled, eager = _pair(grid, lengths=(1.0, 1.5, 1.2))
    g = torch.Generator().manual_seed(4)
    q = eager.sample_free(5000, g)
    dq = (torch.rand(q.shape, generator=g, dtype=torch.float64) * 2 - 1) * 0.5
    a, b = compiled.step(q, dq), eager.step(q, dq)
    assert torch.equal(a.blocked, b.blocked) and int(a.blocked.sum()) > 200
    torch.testing.assert_close(a.q, b.q, atol=1e-9, rtol=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_runs_the_eager_backend_as_the_cpu_does():
    with pytest.raises(ValueError, match="compiled simulator backend runs on CPU tensors"):
        ArmSim("wall", device="cuda", backend="compiled")
    gpu, cpu = ArmSim("wall", device="cuda", dtype=torch.float64), _pair("wall")[0]
    assert gpu.ccd.backend == "eager"
    g = torch.Generator().manual_seed(5)
    q = cpu.sample_free(2000, g)
    dq = (torch.rand(q.shape, generator=g, dtype=torch.float64) * 2 - 1) * cpu.max_step
    a, b = gpu.step(q.cuda(), dq.cuda()), cpu.step(q, dq)
    assert torch.equal(a.blocked.cpu(), b.blocked)
    torch.testing.assert_close(a.q.cpu(), b.q, atol=1e-9, rtol=0)


def test_a_ga_exploration_is_the_same_on_both_backends():
    # float64: the GA sees the same fitness on either backend (to 1e-12 or so), selects the
    # same chromosomes and ends with the same solutions
    from arm_env.exploration.explore import default_ga, explore_global

    compiled, eager = _pair("wall")
    starts = eager.sample_free(12, torch.Generator().manual_seed(6), outside_goal=True)
    found = [
        explore_global(
            sim,
            starts,
            default_ga(sim, trials=1, max_generations=25),
            torch.Generator().manual_seed(7),
        )  # fmt: skip
        for sim in (compiled, eager)
    ]
    a, b = found
    assert torch.equal(a.generations, b.generations) and torch.equal(a.reached, b.reached)
    torch.testing.assert_close(a.actions, b.actions, atol=1e-9, rtol=0)
    torch.testing.assert_close(a.fitness, b.fitness, atol=0, rtol=1e-9)
    assert int(a.reached.sum()) > 0


def test_full_control_steps_fracture_where_the_motion_ends_in_float32():
    # actions of whole control steps: their steps are float32(max_step), a hair above the
    # float64 max_step; the compiled step must clip them as the float32 states do (not to
    # the float64 bound), or a solution and its fractured steps part by an ulp
    from arm_env.exploration.explore import fracture

    sim = ArmSim("wall", backend="compiled")
    g = torch.Generator().manual_seed(8)
    starts = sim.sample_free(400, g)
    whole = torch.randint(-12, 13, (400, 3, 3), generator=g).float()
    actions = whole * torch.tensor(sim.max_step, dtype=torch.float32)
    states, _ = execute(sim, starts, actions)
    parts = fracture(sim, starts, actions)
    last = torch.cumsum(parts.lengths, 0) - 1
    assert float(parts.action.abs().max()) == float(torch.tensor(sim.max_step).float())
    assert torch.equal(parts.next_state[last], states[:, -1])
