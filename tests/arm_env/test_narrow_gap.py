"""The harness's reference on a map whose goal lies in a one-cell tunnel
(``benchmarks/maps/tunnel.txt``): the thesis's grid of one control step finds no path into
it, while the arm gets there — a reference that says "unreachable" where controllers
succeed.  The fine grid's reference is sound there: success never exceeds the reachable
fraction, and no trial takes fewer steps than the bound."""

from pathlib import Path

import pytest
import torch

from arm_env import ArmSim, load_map
from arm_env.control.critics import ArmCriticConfig, ExactValue, arm_controller
from arm_env.harness.evaluate import (
    evaluate,
    harness_generator,
    optimal_steps,
    planner_controller,
    planner_steps,
)
from arm_env.planning.planner import plan

TUNNEL = Path(__file__).resolve().parents[2] / "benchmarks" / "maps" / "tunnel.txt"


@pytest.fixture(scope="module")
def tunnel():
    sim = ArmSim(load_map(TUNNEL))
    return sim, plan(sim)


def test_the_coarse_grid_misses_the_tunnel_and_the_fine_grid_finds_it(tunnel):
    sim, fine = tunnel
    coarse = plan(sim, reach=1)
    q = sim.sample_free(200, torch.Generator().manual_seed(0), outside_goal=True)
    assert not bool(torch.isfinite(planner_steps(coarse, q)).any())
    assert float(torch.isfinite(optimal_steps(fine, q)).double().mean()) > 0.95
    assert float(torch.isfinite(planner_steps(fine, q)).double().mean()) > 0.95


@pytest.mark.parametrize("controller", ["planner", "exact critic"])
def test_on_the_tunnel_no_controller_beats_the_reference(tunnel, controller):
    sim, p = tunnel
    if controller == "planner":
        act = planner_controller(p)
    else:  # the shortest search measured: the step box, valued where the step ends
        config = ArmCriticConfig(
            critic="exact", interpolate=True, step="box", score="step", lattice=True
        )
        critic = ExactValue(p, config.gamma, config.interpolate)
        act = arm_controller(sim, critic, config, torch.Generator().manual_seed(0)).act
    ev = evaluate(sim, act, trials=100, horizon=50, generator=harness_generator(0), plan=p)
    s = ev.summary()
    assert s["success_rate"] >= 0.95  # the arm threads the tunnel …
    assert s["success_rate"] <= s["reachable_fraction"]  # … where the reference says it can
    reached = ev.reached
    assert bool((ev.steps[reached].double() >= ev.optimal_steps[reached]).all())
    assert s["path_ratio"] >= 1.0


# thin (one-cell) bars, the goal behind one of them by its one-cell gap, single cells in the way
THIN_BARS = """\
....................
....................
.............#......
.........#...#......
.............#......
.............#......
.....#.......#......
.....#.......#......
.....#.......#......
.....#.........G....
.....#.......#......
.....#.......#......
.....#.......#..#...
.....#.......#......
.............#......
.........#...#......
.............#......
....................
....................
....................
"""


@pytest.fixture(scope="module")
def thin_bars():
    from arm_env.world.maps import from_text

    sim = ArmSim(from_text(THIN_BARS))
    return sim, plan(sim)


@pytest.mark.parametrize("world", ["tunnel", "thin_bars"])
def test_the_planner_reaches_the_goal_from_every_start_the_reference_calls_reachable(
    world, request
):
    sim, p = request.getfixturevalue(world)
    ev = evaluate(sim, planner_controller(p), trials=200, horizon=60,
                  generator=harness_generator(0), plan=p)  # fmt: skip
    s = ev.summary()
    assert 0.2 < s["reachable_fraction"]  # starts to judge on both sides of the bars
    assert s["success_rate"] == s["reachable_fraction"] and s["reachable_success_rate"] == 1.0
    # and the executed planner takes exactly the steps the table claims for its starts
    claimed = planner_steps(p, ev.q[:, 0])
    assert torch.equal(torch.isfinite(claimed), torch.isfinite(ev.planner_steps))
    finite = torch.isfinite(claimed)
    assert torch.equal(claimed[finite], ev.planner_steps[finite])


def test_a_plan_that_over_claims_is_not_believed(thin_bars):
    """A plan whose table calls every free grid state a few steps from the goal (a bug, a
    forged cache): the harness counts only the starts an executed path reaches."""
    import dataclasses

    sim, p = thin_bars
    honest = evaluate(sim, planner_controller(p), trials=100, horizon=60,
                      generator=harness_generator(1), plan=p).summary()  # fmt: skip
    steps = torch.where(p.free, p.steps.clamp_min(0).clamp_max(3), p.steps)
    forged = dataclasses.replace(p, steps=steps, bound=steps.clone())
    claimed = torch.isfinite(planner_steps(forged, sim.sample_free(100, torch.Generator())))
    assert float(claimed.double().mean()) == 1.0  # the forged table claims every start
    judged = evaluate(sim, planner_controller(forged), trials=100, horizon=60,
                      generator=harness_generator(1), plan=forged).summary()  # fmt: skip
    assert judged["reachable_fraction"] <= honest["reachable_fraction"]
    assert judged["success_rate"] == judged["reachable_fraction"]
    assert judged["reachable_fraction"] < 1.0
