"""One critic of every goal (goal-conditioned control): the roadmap critic's values against
the graph continuation they claim to be, its goal cells, and the exploration for every goal."""

import math

import pytest
import torch

from arm_env import ArmSim
from arm_env.control.critics import (
    ArmCriticConfig,
    arm_goal_steps,
    learn_goal_critic,
    node_moves,
    random_goal_starts,
    with_goals,
)
from arm_env.control.plant import split_state
from arm_env.exploration.explore import explore_and_save, load_exploration
from torchfuzzy import NotFittedError
from torchfuzzy.control import GoalCritic, SinglePassConfig, graph_continuation


def _roadmap(sim, count=3000, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = sim.sample_free(count, g)
    return with_goals(q, torch.zeros(2, dtype=torch.long))


def _critic(sim, walls=0):
    step = sim.max_step
    config = SinglePassConfig(radius=0.5 * step, sigma=0.5 * step, graph=True, walls=walls,
                              wall_sigma=0.5 * step)  # fmt: skip
    n = sim.n_joints
    from arm_env.control.critics import arm_features
    from arm_env.control.value import angle_circles, collision_states

    walls_at = lambda count, g: with_goals(collision_states(sim, count, g), torch.zeros(2).long())  # noqa: E731
    return GoalCritic(
        2 * n, config, arm_features(sim), lambda s: split_state(s, n)[1], arm_goal_steps(sim),
        node_moves(sim, 2.0), wall_states=walls_at, circles=angle_circles(n),
    )  # fmt: skip


def test_sample_goals_are_free_cells_the_tip_reaches():
    sim = ArmSim("wall")
    goals = sim.sample_goals(500, torch.Generator().manual_seed(1))
    assert goals.shape == (500, 2) and goals.dtype == torch.long
    assert not bool(sim.map.occupancy[goals[:, 0], goals[:, 1]].any())
    # every cell is as far from the base as the arm reaches, and many differ
    centre = torch.stack([sim.height / 2 - goals[:, 0] - 0.5, goals[:, 1] - sim.width / 2 + 0.5])
    assert bool((centre.norm(dim=0) <= sum(sim.params.lengths) + 1).all())
    assert len({tuple(g) for g in goals.tolist()}) > 100


def test_node_values_are_the_graph_continuation_from_the_goals_nodes():
    """Dijkstra's values equal the Bellman-Ford continuation (``graph_continuation``) of 100
    at the goal's nodes and 100·γ one step from it, over the same moves."""
    sim = ArmSim("wall", dtype=torch.float64)
    critic = _critic(sim)
    info = critic.fit(_roadmap(sim))
    assert info["nodes"] > 1000 and info["graph_moves"] > info["nodes"]
    nodes = critic.node_states
    source, target, steps = node_moves(sim, 2.0)(nodes)
    for goal in ((10, 3), (4, 15)):
        cell = torch.tensor(goal)
        start = arm_goal_steps(sim)(nodes, cell)
        assert bool((start == 0).any())
        before = torch.where(torch.isfinite(start), 100 * 0.97 ** start.clamp_max(1), 0.0)
        expected, _ = graph_continuation(before, source, target, steps, 0.97)
        got = critic.node_values(cell)
        assert torch.allclose(got, expected, rtol=1e-12, atol=1e-12)
        assert float((got > 0).double().mean()) > 0.5  # most of the roadmap reaches it


def test_each_state_is_valued_for_its_own_goal():
    sim = ArmSim("wall", dtype=torch.float64)
    critic = _critic(sim, walls=50)
    critic.fit(_roadmap(sim), torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(5)
    q = sim.sample_free(64, g)
    near, far = sim.tip_cells(q), torch.tensor([[10, 3]]).expand(64, 2)
    both = torch.cat([with_goals(q, near), with_goals(q, far)])
    values = critic(both)
    assert values.shape == (128,)
    # the tip's own cell is worth more than a goal across the map, state by state
    assert float((values[:64] > values[64:]).double().mean()) > 0.9
    # one batch of mixed goals is each goal's batch alone
    assert torch.allclose(values[:64], critic(with_goals(q, near)), atol=1e-12)
    assert torch.allclose(values[64:], critic(with_goals(q, far)), atol=1e-12)


def test_learn_adds_states_and_forgets_the_goals_values():
    sim = ArmSim("wall", dtype=torch.float64)
    critic = _critic(sim)
    first = critic.fit(_roadmap(sim, 1000))
    before = critic.node_values(torch.tensor([10, 3])).clone()
    more = critic.learn(_roadmap(sim, 1000, seed=1))
    assert critic.samples == 2000 and more["nodes"] > first["nodes"]
    assert critic.node_values(torch.tensor([10, 3])).shape[0] > before.shape[0]


def test_goal_critic_errors():
    sim = ArmSim("wall")
    critic = _critic(sim)
    with pytest.raises(NotFittedError, match="not been fitted"):
        critic(with_goals(sim.sample_free(2), torch.tensor([10, 3])))
    with pytest.raises(ValueError, match="non-empty"):
        critic.fit(torch.zeros(0, 5))
    with pytest.raises(ValueError, match="variant='antq' and graph=True"):
        GoalCritic(6, SinglePassConfig(), lambda s: s, lambda s: s, lambda s, g: s, lambda s: s)
    with pytest.raises(ValueError, match="goals='random'"):
        ArmCriticConfig(critic="td-mlp", goals="random")
    with pytest.raises(ValueError, match="reach > 0"):
        ArmCriticConfig(reach=0, goals="random")


def test_exploration_for_every_goal_saves_each_starts_goal_and_is_checked(tmp_path):
    sim = ArmSim("wall")
    path = tmp_path / "exploration.pt"
    fractured = explore_and_save(sim, 12, path, seed=0, max_generations=60, goals=True,
                                 progress=False)  # fmt: skip
    loaded = load_exploration(path, sim)
    goals = loaded.solutions.goals
    assert loaded.provenance.kind == "goals" and goals.shape == (12, 2)
    assert len({tuple(g) for g in goals.tolist()}) > 6  # the starts' own goals
    assert fractured.n_paths == 12
    # each path's steps are in its own goal where the record says (the map's would differ)
    reached = loaded.solutions.reached
    assert torch.equal(reached, sim.reached(loaded.solutions.states[:, -1], goals))
    assert bool(reached.any())  # so that the goals decide some recorded steps
    data = torch.load(path, weights_only=True)
    data["goals"][:] = torch.tensor([0, 0])  # a corner: no path ends in it
    torch.save(data, tmp_path / "edited.pt")
    with pytest.raises(ValueError, match="is not what the simulator does"):
        load_exploration(tmp_path / "edited.pt", sim)


def test_learn_goal_critic_dreams_random_goals():
    sim = ArmSim("wall")
    g = torch.Generator().manual_seed(0)
    from arm_env.exploration.fracture import fracture

    q = sim.sample_free(40, g)
    actions = (torch.rand(40, 3, 3, generator=g) * 2 - 1) * math.pi / 2
    fractured = fracture(sim, q, actions)
    config = ArmCriticConfig(goals="random", dream=1, dream_arms=32, horizon=10, walls=20)
    critic, info = learn_goal_critic(config, sim, fractured, g, show=False)
    assert info["samples"] > fractured.transitions.state.shape[0]  # the dreams joined it
    assert "dream_reached_0" in info and info["wall_nodes"] == 20
    sample = random_goal_starts(sim, g)(8)
    assert sample.shape == (8, 5)
    assert not bool(sim.reached(sample[:, :3], split_state(sample, 3)[1]).any())


def test_the_roadmap_critic_learns_the_maps_goal_through_learn_critic():
    from arm_env.control.critics import learn_critic
    from arm_env.control.plant import with_map_goal
    from arm_env.exploration.fracture import fracture

    sim = ArmSim("wall")
    g = torch.Generator().manual_seed(0)
    q = sim.sample_free(40, g)
    actions = (torch.rand(40, 3, 3, generator=g) * 2 - 1) * math.pi / 2
    config = ArmCriticConfig(critic="nnc-roadmap", dream=1, dream_arms=32, horizon=10, walls=20)
    critic, info = learn_critic(config, sim, fracture(sim, q, actions), g, show=False)
    assert isinstance(critic, GoalCritic) and info["wall_nodes"] == 20
    assert info["samples"] > 40 * 3 and "dream_reached_0" in info  # the dreams joined it
    states = critic.node_states
    assert torch.equal(split_state(states, 3)[1][0], torch.zeros(2, dtype=torch.long))
    value = critic(with_map_goal(sim, split_state(states, 3)[0]))
    inside = sim.reached(split_state(states, 3)[0], sim.goal)
    assert bool(inside.any()) and bool((value[inside] > 90).all())
    assert critic(with_map_goal(sim, torch.zeros(0, 3))).shape == (0,)  # no states: no values
    with pytest.raises(ValueError, match="reach > 0"):
        ArmCriticConfig(critic="nnc-roadmap", reach=0)
