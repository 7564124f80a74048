"""The controller architecture on a plant that is not the arm: a 2-D integrator s' = s + a,
terminal within 0.1 of the origin (the blocks must work for any batched plant)."""

import dataclasses
import math

import pytest
import torch

from torchfuzzy import MLP
from torchfuzzy.control import (
    MODES,
    AdaptiveModel,
    BoxSearch,
    Evaluator,
    Mocca,
    Plant,
    PlantStep,
    Policy,
    Rewarder,
    Transitions,
    polyak_update,
    rollout,
    td_target,
)
from torchfuzzy.records import TensorRecord


class Integrator(Plant):
    def __init__(self):
        super().__init__(2, 2)
        self.calls = 0

    def transition(self, state, action):
        self.check_pair(state, action)
        self.calls += 1
        nxt = state + action
        return PlantStep(next_state=nxt, terminated=nxt.norm(dim=-1) < 0.1)


class Towards(torch.nn.Module):  # a hand-made policy: a step of 0.2 towards the origin
    def forward(self, state):
        return -0.2 * state / state.norm(dim=-1, keepdim=True).clamp_min(1e-9)


class Distance(MLP):  # an evaluator's Function: minus the distance to the origin
    def __init__(self):
        super().__init__(2, (), 1)

    def forward_flat(self, x):
        return -x.norm(dim=-1, keepdim=True)


def _reward(state, action, step):
    return state.norm(dim=-1) - step.next_state.norm(dim=-1)


def _mocca(**kw):
    evaluator = Evaluator(Distance())
    search = BoxSearch(-0.2, 0.2, 2, candidates=32, generator=torch.Generator().manual_seed(0))
    return Mocca(evaluator=evaluator, search=search, rewarder=Rewarder(_reward), **kw)


def test_every_mode_is_listed_and_an_unknown_one_is_refused():
    assert set(MODES) == {
        "exploitation", "exploration", "planning", "validation", "perception", "dreaming"
    }  # fmt: skip
    with pytest.raises(ValueError, match="unknown Mocca mode 'sleep'"):
        Mocca().run("sleep", torch.zeros(1, 2))
    with pytest.raises(ValueError, match="needs a policy"):
        Mocca(plant=Integrator()).run("exploitation", torch.zeros(1, 2))


def test_exploitation_drives_the_plant_and_ends_episodes_at_the_goal():
    plant = Integrator()
    start = torch.tensor([[1.0, 0.0], [0.0, -0.5]])
    done = _mocca(plant=plant, policy=Towards()).run("exploitation", start, steps=8)
    # ended episodes leave the batch: once both have ended the plant is not called again
    assert done.state.shape == (8, 2, 2) and plant.calls == 5
    # arm 0 needs 5 steps of 0.2; arm 1 (float32: -0.5 + 0.2 + 0.2 is -0.10000001) needs 3
    assert done.terminated.float().argmax(0).tolist() == [4, 2]
    assert done.alive.sum(0).tolist() == [5, 3]
    assert bool((done.next_state[-1].norm(dim=-1) < 0.1).all())
    assert torch.equal(done.next_state[-1], done.next_state[4])  # left where it ended
    assert not bool(done.truncated.any())
    flat = done.flat()
    # the rewards telescope: start distances less end distances
    progress = start.norm(dim=-1).sum() - done.next_state[-1].norm(dim=-1).sum()
    assert flat.batch_size == 8 and torch.allclose(flat.reward.sum(), progress)


def test_exploration_and_planning_search_with_the_evaluator_on_the_model():
    plant, model = Integrator(), Integrator()
    mocca = _mocca(plant=plant, model=model)
    start = torch.tensor([[1.0, 1.0]])
    explored = mocca.run("exploration", start, steps=3)
    assert plant.calls == 3  # and the search's predictions went to the model
    assert float(explored.next_state[-1].norm()) < float(start.norm()) - 0.5
    calls = plant.calls
    planned = mocca.run("planning", start, steps=3)
    assert plant.calls == calls  # planning never touches the plant
    assert torch.equal(planned.next_state[-1], explored.next_state[-1])  # same seedless box


def test_validation_judges_the_policy_on_the_model_without_moving_the_plant():
    plant, model = Integrator(), Integrator()
    mocca = _mocca(plant=plant, model=model, policy=Towards())
    transitions, value = mocca.run("validation", torch.tensor([[3.0, 0.0], [0.3, 0.0]]), steps=2)
    assert plant.calls == 0
    torch.testing.assert_close(value, torch.tensor([-2.6, 100.0]))  # reached: the goal value


def test_dreaming_starts_from_the_states_it_chose():
    model = Integrator()
    mocca = _mocca(model=model, policy=Towards())
    chosen = torch.tensor([[5.0, 0.0], [0.0, 7.0], [-4.0, 0.0]])
    dreamt = mocca.run("dreaming", steps=2, sample_state=lambda b: chosen[:b], batch=3)
    assert torch.equal(dreamt.state[0], chosen)


def test_perception_lowers_the_evaluators_td_error():
    torch.manual_seed(0)
    model = Integrator()
    evaluator = Evaluator(MLP(2, (16,), 1))
    mocca = Mocca(
        model=model, evaluator=evaluator, rewarder=Rewarder(_reward), gamma=0.9, goal_value=1.0
    )
    start = torch.rand(64, 2) * 4 - 2
    transitions = rollout(Towards(), model, start, 6)
    optimizer = torch.optim.Adam(evaluator.parameters(), lr=1e-2)
    errors = [
        mocca.run("perception", transitions=transitions, optimizer=optimizer) for _ in range(150)
    ]
    assert errors[-1] < 0.2 * errors[0]


def test_the_adaptive_model_learns_the_plant_online():
    torch.manual_seed(0)
    plant = Integrator()
    model = AdaptiveModel(MLP(4, (32,), 2), 2, 2, lr=1e-2)
    mocca = Mocca(plant=plant, adaptive_model=model, policy=Towards())
    probe = torch.rand(256, 2) * 4 - 2
    probe_action = Towards()(probe)
    before = model.prediction_error(probe, probe_action, probe + probe_action)
    for _ in range(60):
        mocca.run("exploitation", torch.rand(128, 2) * 4 - 2, steps=3)
    after = model.prediction_error(probe, probe_action, probe + probe_action)
    assert after < 0.1 * before and after < 0.05
    with pytest.raises(ValueError, match="must map 4 inputs to 2 outputs"):
        AdaptiveModel(MLP(3, (4,), 2), 2, 2)


def test_policy_clamps_and_rollout_checks_the_actor():
    policy = Policy(MLP(2, (), 2), -0.1, 0.1)
    with torch.no_grad():
        policy.function.layers[0].weight.fill_(10.0)
    with torch.no_grad():
        assert float(policy(torch.ones(3, 2)).abs().max()) == pytest.approx(0.1)
    with pytest.raises(ValueError, match=r"actor must return shape \(3, 2\)"):
        rollout(lambda s: torch.zeros(3, 1), Integrator(), torch.ones(3, 2), 2)


def test_td_target_and_polyak():
    reward = torch.tensor([1.0, 1.0, 0.0])
    nxt = torch.tensor([10.0, 10.0, 5.0])
    terminated = torch.tensor([False, True, False])
    got = td_target(reward, nxt, terminated, gamma=0.9, goal_value=100.0)
    assert got.tolist() == pytest.approx([10.0, 101.0, 4.5])
    target, source = MLP(2, (3,), 1), MLP(2, (3,), 1)
    before = [p.clone() for p in target.parameters()]
    polyak_update(target, source, 0.25)
    for b, t, s in zip(before, target.parameters(), source.parameters()):
        torch.testing.assert_close(t, 0.75 * b + 0.25 * s)
    with pytest.raises(ValueError, match="tau must lie"):
        polyak_update(target, source, 0.0)


@dataclasses.dataclass
class _Pair(TensorRecord):
    x: torch.Tensor
    y: torch.Tensor
    note: str = "kept"


def test_tensor_records_index_join_and_round_trip():
    a = _Pair(x=torch.arange(6.0).reshape(3, 2), y=torch.tensor([1, 2, 3]))
    joined = _Pair.cat([a, a[1:]])
    assert joined.batch_size == 5 and joined.y.tolist() == [1, 2, 3, 2, 3]
    assert a[-1].y.tolist() == [3] and a[0].x.shape == (1, 2)
    back = _Pair.from_dict(joined.as_dict())
    assert torch.equal(back.x, joined.x) and back.note == "kept"
    with pytest.raises(ValueError, match="has no field"):
        _Pair.from_dict({"x": a.x, "y": a.y, "z": 1})
    with pytest.raises(ValueError, match="needs field 'y'"):
        _Pair.from_dict({"x": a.x})
    t = Transitions(*(torch.zeros(2, 3, 1) for _ in range(7)))
    assert t.batch_size == 2


def test_the_adaptive_model_learns_beside_a_differentiable_policy():
    # the policy's graph must not leak into the model's update (nor be kept by the rollout)
    torch.manual_seed(0)
    policy = Policy(MLP(2, (8,), 2), -0.2, 0.2)
    model = AdaptiveModel(MLP(4, (8,), 2), 2, 2)
    mocca = Mocca(plant=Integrator(), adaptive_model=model, policy=policy)
    for _ in range(3):
        mocca.run("exploitation", torch.rand(16, 2), steps=4)
    assert math.isfinite(model.last_error)
    assert all(p.grad is None for p in policy.parameters())


@pytest.mark.parametrize(("n", "count"), [(2, 8), (3, 26), (5, 42), (6, 76)])
def test_the_step_lattice_is_whole_up_to_three_joints_then_corners_and_faces(n, count):
    """{−1, 0, 1}^n without 0 up to three joints; beyond, the 2^n corners and 2n faces."""
    from torchfuzzy.control import StateSearch

    search = StateSearch(width=2.0, bound=1.0, action_size=n, lattice=True)
    points = search._steps_lattice(torch.zeros(1, dtype=torch.float64), torch.tensor(2.0))
    assert points.shape == (count, n)
    assert len({tuple(p) for p in points.tolist()}) == count  # all different
    steps = points * 2  # in units of the bound
    assert bool((steps.abs().amax(1) == 1).all())
    if n > 3:  # every joint at full step, or one alone
        ones = (steps.abs() == 1).sum(1)
        assert bool(((ones == n) | (ones == 1)).all())
