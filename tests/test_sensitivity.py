"""Tests aimed at one-line breakages the rest of the suite would let through: each checks a
figure whose wrong form gives a different number on a case built to tell them apart."""

import math

import pytest
import torch

from arm_env.harness.evaluate import Evaluation
from torchfuzzy import MLP, NNC
from torchfuzzy.control import ADHDP, lambda_returns
from torchfuzzy.distributed import BlockCheckpoints, CheckpointError, World


def test_lambda_returns_do_not_bootstrap_past_a_goal_in_the_middle_of_a_path():
    """A path that passes through the goal at its second step and goes on: the step into the
    goal returns γ · goal_value, whatever the steps after it are worth."""
    g, lam = 0.9, 0.5
    next_value = torch.tensor([10.0, 20.0, 30.0, 40.0], dtype=torch.float64)
    terminated = torch.tensor([False, True, False, False])
    path = torch.zeros(4, dtype=torch.long)
    returns = lambda_returns(next_value, terminated, path, g, lam, goal_value=100.0)
    assert float(returns[1]) == pytest.approx(g * 100.0)
    # the step before it mixes its own next value with that return
    assert float(returns[0]) == pytest.approx(g * ((1 - lam) * 10.0 + lam * g * 100.0))
    assert float(returns[3]) == pytest.approx(g * 40.0)  # the last step bootstraps


def test_the_stable_adhdp_target_uses_the_target_networks():
    torch.manual_seed(0)
    adhdp = ADHDP(MLP(2, (8,), 1, dtype=torch.float64), MLP(3, (8,), 1, dtype=torch.float64),
                  bound=1.0, form="stable", target_noise=0.0, gamma=0.9)  # fmt: skip
    with torch.no_grad():  # the online critic moves away from its target copy
        for p in adhdp.critic.parameters():
            p.add_(0.5)
    g = torch.Generator().manual_seed(1)
    s = torch.rand(16, 2, generator=g, dtype=torch.float64)
    s2 = torch.rand(16, 2, generator=g, dtype=torch.float64)
    a = torch.rand(16, 1, generator=g, dtype=torch.float64) * 2 - 1
    r = torch.rand(16, generator=g, dtype=torch.float64)
    done = torch.zeros(16, dtype=torch.bool)
    with torch.no_grad():
        target = r + 0.9 * adhdp.q(s2, adhdp.target_actor(s2), adhdp.target_critic)
        online = r + 0.9 * adhdp.q(s2, adhdp.target_actor(s2))
        expected = ((adhdp.q(s, a) - target) / adhdp.value_scale).square().mean()
        wrong = ((adhdp.q(s, a) - online) / adhdp.value_scale).square().mean()
    assert abs(float(expected - wrong)) > 1e-3  # the case tells the two apart
    loss = adhdp.critic_loss(s, a, r, s2, done)
    assert float(loss.detach()) == pytest.approx(float(expected), rel=1e-12)


def test_path_ratio_and_reachable_success_on_trials_with_unreachable_starts():
    """Four trials: two reachable and reached (ratios 2 and 1.5), one reachable and missed,
    one unreachable (and missed).  Plain success is 2/4; reachable success 2/3."""
    n = 4
    evaluation = Evaluation(
        q=torch.zeros(n, 11, 3), goal=torch.zeros(n, 2, dtype=torch.long),
        steps=torch.tensor([8, 6, 10, 10]), reached=torch.tensor([True, True, False, False]),
        final_distance=torch.tensor([0.0, 0.0, 3.0, 5.0]),
        start_distance=torch.ones(n), path_length=torch.ones(n),
        blocked_steps=torch.zeros(n, dtype=torch.long),
        optimal_steps=torch.tensor([4.0, 4.0, 5.0, math.inf], dtype=torch.float64),
        planner_steps=torch.tensor([5.0, 6.0, 5.0, math.inf], dtype=torch.float64),
    )  # fmt: skip
    summary = evaluation.summary()
    assert summary["success_rate"] == 0.5
    assert summary["reachable_fraction"] == 0.75
    assert summary["reachable_success_rate"] == pytest.approx(2 / 3)
    assert summary["path_ratio"] == pytest.approx((8 / 4 + 6 / 4) / 2)  # steps ÷ optimum
    assert summary["planner_path_ratio"] == pytest.approx((8 / 5 + 6 / 6) / 2)


def test_a_manifest_key_on_one_side_only_is_a_difference_and_nan_is_the_same(tmp_path):
    world = World()
    BlockCheckpoints(tmp_path, {"a": 1, "b": None, "rate": math.nan}, world)
    BlockCheckpoints(tmp_path, {"a": 1, "b": None, "rate": math.nan}, world)  # the same run
    with pytest.raises(CheckpointError, match=r"b: checkpoint None, this run \(none\)"):
        BlockCheckpoints(tmp_path, {"a": 1, "rate": math.nan}, world)
    with pytest.raises(CheckpointError, match=r"ga.population: checkpoint 100, this run 50"):
        folder = tmp_path / "ga"
        BlockCheckpoints(folder, {"ga": {"genes": 9, "population": 100}}, world)
        BlockCheckpoints(folder, {"ga": {"genes": 9, "population": 50}}, world)


def test_nnc_local_inference_keeps_its_bound_far_from_every_node():
    """Queries 5σ from the nearest node (value 0) and 6.05σ from a node of value 100 that
    the local sum leaves out: its weight is small but not negligible against 1e-6 · 100, so
    the local evaluation must fall back to the full sum."""
    sigma = 1.0
    nnc = NNC(2, 1, radius=0.1, sigma=sigma, mode="mean", bias=1e-15, dtype=torch.float64)
    far = torch.stack([torch.full((14,), 100.0), torch.arange(14.0) * 30], -1)
    centers = torch.cat([torch.tensor([[0.0, 0.0], [11.05, 0.0]]), far]).double()
    values = torch.zeros(16, 1, dtype=torch.float64)
    values[1] = 100.0
    nnc.add_nodes(centers, values)
    x = torch.stack([torch.full((64,), 5.0), torch.linspace(-0.01, 0.01, 64)], -1).double()
    with torch.no_grad():
        local, dense = nnc._forward_local(x), nnc.forward_dense(x)
    assert float(dense.abs().max()) > 1e-4  # the left-out node matters at this bound …
    assert float((local - dense).abs().max()) <= 1e-6 * 100  # … and kept: the documented bound
