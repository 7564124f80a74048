"""Value assignment (§8.3.3–8.3.4), the TD(λ) critic and the state search (§8.3.1–8.3.2)."""

import math

import pytest
import torch

from torchfuzzy import MLP, NNC
from torchfuzzy.control import (
    Paths,
    StateSearch,
    TDCritic,
    Transitions,
    ant_q_values,
    lambda_returns,
    path_values,
    rollout,
    value_samples,
)
from torchfuzzy.control.blocks import Plant, PlantStep

G = 0.9  # a discount whose powers are easy to read


def _paths(states, terminated, path):
    """Path-major transitions over 1-D states: step t goes from states[t] to its next."""
    s = torch.tensor(states, dtype=torch.float64)[:, None]
    nxt = s + 1
    t = len(states)
    return Transitions(
        state=s,
        action=torch.ones(t, 1, dtype=torch.float64),
        reward=torch.zeros(t, dtype=torch.float64),
        next_state=nxt,
        terminated=torch.tensor(terminated),
        truncated=torch.zeros(t, dtype=torch.bool),
        alive=torch.ones(t, dtype=torch.bool),
    ), torch.tensor(path)


def test_path_values_by_hand():
    # path 0: three steps, the last reaches the goal; path 1: two steps, ends short (end 50);
    # path 2: passes through the goal after its first step and ends short after its second
    tr, path = _paths(
        [0, 1, 2, 10, 11, 20, 21],
        [False, False, True, False, False, True, False],
        [0, 0, 0, 1, 1, 2, 2],
    )
    end = torch.tensor([0.0, 50.0, 40.0], dtype=torch.float64)
    v = path_values(tr, path, end, gamma=G, goal_value=100.0)
    expected = [100 * G**3, 100 * G**2, 100 * G, 50 * G**2, 50 * G, 100 * G, 40 * G]
    torch.testing.assert_close(v, torch.tensor(expected, dtype=torch.float64))


def test_value_samples_walk_each_path_from_its_end():
    tr, path = _paths([0, 1, 2, 10, 11], [False, False, True, False, False], [0, 0, 0, 1, 1])
    end = torch.tensor([0.0, 50.0], dtype=torch.float64)
    v = path_values(tr, path, end, G)
    states, values, of = value_samples(tr, path, v, end, G)
    # path 0: goal state 3 (100), then 2, 1, 0; path 1: final state 12 (50), then 11, 10
    assert states[:, 0].tolist() == [3, 2, 1, 0, 12, 11, 10]
    expected = [100, 100 * G, 100 * G**2, 100 * G**3, 50, 50 * G, 50 * G**2]
    torch.testing.assert_close(values, torch.tensor(expected, dtype=torch.float64))
    assert of.tolist() == [0, 0, 0, 0, 1, 1, 1]


def test_path_values_refuse_transitions_out_of_path_order():
    tr, _ = _paths([0, 1], [False, True], [0, 0])
    with pytest.raises(ValueError, match="path-major"):
        path_values(tr, torch.tensor([1, 0]), torch.zeros(2), G)


def test_ant_q_continues_a_crossing_path_from_the_better_value():
    # Fig 8.35/8.36: a short path A (walk order: goal, a2, a1) and a long path B that crosses
    # A's node of a2 far from its own end.  Nodes: one per sample, except that B's crossing
    # sample shares A's node 1.
    base = torch.tensor(
        [100, 100 * G, 100 * G**2]  # A: nodes 0, 1, 2
        + [100, 100 * G, 100 * G**2, 100 * G**3, 100 * G**4, 100 * G**5],  # B
        dtype=torch.float64,
    )
    node = torch.tensor([0, 1, 2, 3, 4, 5, 1, 6, 7])  # B's 4th sample meets node 1
    path = torch.tensor([0, 0, 0, 1, 1, 1, 1, 1, 1])
    values, sweeps = ant_q_values(base, node, path, G)
    # B continues from node 1's value 100 G, and its earlier states follow it
    expected_b = [100, 100 * G, 100 * G**2, 100 * G, 100 * G**2, 100 * G**3]
    torch.testing.assert_close(values[3:], torch.tensor(expected_b, dtype=torch.float64))
    torch.testing.assert_close(values[:3], base[:3])  # A is not lowered
    assert sweeps == 2  # one sweep changes B, the next confirms nothing changes
    # the order of the paths does not matter
    swap = torch.tensor([3, 4, 5, 6, 7, 8, 0, 1, 2])
    other, _ = ant_q_values(base[swap], node[swap], torch.tensor([0] * 6 + [1] * 3), G)
    torch.testing.assert_close(other, values[swap])


def test_ant_q_leaves_plain_values_alone_without_crossings():
    base = torch.tensor([100, 90, 81, 50, 45], dtype=torch.float64)
    values, sweeps = ant_q_values(base, torch.arange(5), torch.tensor([0, 0, 0, 1, 1]), G)
    torch.testing.assert_close(values, base)
    assert sweeps == 1


def test_wall_nodes_pull_the_value_to_zero_at_their_states():
    # training data on both sides of an obstacle at [0.1, 0.5] (no data there, §8.3.5)
    x = torch.cat([torch.linspace(-1, 0.1, 45), torch.linspace(0.5, 1, 21)]).double()[:, None]
    nnc = NNC(1, 1, radius=0.05, sigma=0.05, mode="max", dtype=torch.float64)
    nnc.fit(x, torch.full_like(x, 80.0))
    wall = torch.tensor([[0.3]], dtype=torch.float64)
    before = float(nnc(wall))  # normalisation extrapolates the nearest nodes into the wall
    nnc.add_nodes(wall, torch.zeros(1, 1, dtype=torch.float64), sigma=0.05)
    assert before == pytest.approx(80.0)
    assert float(nnc(wall)) < 1e-3  # the wall node dominates at its own state
    assert float(nnc(torch.tensor([[-0.5]], dtype=torch.float64))) == pytest.approx(80.0)


def test_lambda_returns_by_hand():
    # one path of three steps ending in the goal, a second of two truncated steps
    next_value = torch.tensor([10.0, 20.0, 30.0, 40.0, 50.0], dtype=torch.float64)
    terminated = torch.tensor([False, False, True, False, False])
    path = torch.tensor([0, 0, 0, 1, 1])
    one_step = lambda_returns(next_value, terminated, path, G, 0.0, 100.0)
    torch.testing.assert_close(
        one_step, torch.tensor([G * 10, G * 20, G * 100, G * 40, G * 50], dtype=torch.float64)
    )
    monte_carlo = lambda_returns(next_value, terminated, path, G, 1.0, 100.0)
    torch.testing.assert_close(
        monte_carlo,
        torch.tensor([100 * G**3, 100 * G**2, 100 * G, 50 * G**2, 50 * G], dtype=torch.float64),
    )
    half = lambda_returns(next_value, terminated, path, G, 0.5, 100.0)
    g1 = G * 100
    g0 = G * (0.5 * 20 + 0.5 * g1)
    assert float(half[0]) == pytest.approx(G * (0.5 * 10 + 0.5 * g0))


def test_td_critic_learns_the_exact_values_of_a_chain():
    # five states (one-hot), each stepping to the next; the last step reaches the goal
    torch.manual_seed(0)
    eye = torch.eye(5, dtype=torch.float64)
    tr = Transitions(
        state=eye,
        action=torch.zeros(5, 1, dtype=torch.float64),
        reward=torch.zeros(5, dtype=torch.float64),
        next_state=torch.cat([eye[1:], torch.zeros(1, 5, dtype=torch.float64)]),
        terminated=torch.tensor([False, False, False, False, True]),
        truncated=torch.zeros(5, dtype=torch.bool),
        alive=torch.ones(5, dtype=torch.bool),
    )
    function = MLP(5, (16,), 1, output="sigmoid", dtype=torch.float64)
    critic = TDCritic(function, gamma=G, lam=0.5, lr=1e-2, batch_size=5)
    for _ in range(1500):
        critic.fit(Paths(tr, torch.zeros(5, dtype=torch.long)))
    exact = torch.tensor([100 * G ** (5 - i) for i in range(5)], dtype=torch.float64)
    torch.testing.assert_close(critic(eye), exact, atol=0.5, rtol=0)
    assert critic.td_error(tr) < 0.5


class _Line(Plant):
    """A 1-D plant that moves by its action; terminal beyond 3."""

    def __init__(self):
        super().__init__(1, 1)

    def transition(self, state, action):
        nxt = state + action
        return PlantStep(next_state=nxt, terminated=nxt[:, 0] > 3)


def test_paths_from_a_rollout_and_joined_keep_episodes_apart():
    done = rollout(lambda s: torch.ones_like(s), _Line(), torch.tensor([[0.0], [2.5]]), 5)
    paths = Paths.from_rollout(done)
    assert paths.path.tolist() == [0, 0, 0, 0, 1]  # the second episode ends after one step
    assert paths.transitions.state[:, 0].tolist() == [0.0, 1.0, 2.0, 3.0, 2.5]
    assert paths.reached.tolist() == [True, True]
    assert paths.starts[:, 0].tolist() == [0.0, 2.5]
    assert paths.final_states[:, 0].tolist() == [4.0, 3.5]
    joined = Paths.cat([paths, paths])
    assert joined.path.tolist() == [0, 0, 0, 0, 1, 2, 2, 2, 2, 3]
    assert joined.transitions.state.shape == (10, 1)
    kept = joined.select(torch.tensor([False, True, True, False]))
    assert kept.path.tolist() == [0, 1, 1, 1, 1]  # renumbered
    assert kept.transitions.state[:, 0].tolist() == [2.5, 0.0, 1.0, 2.0, 3.0]


def test_paths_refuse_what_is_not_path_major():
    t = _Line().transition(torch.zeros(3, 1), torch.ones(3, 1))
    steps = Transitions(
        state=torch.zeros(3, 1), action=torch.ones(3, 1), reward=torch.zeros(3),
        next_state=t.next_state, terminated=t.terminated,
        truncated=torch.zeros(3, dtype=torch.bool), alive=torch.ones(3, dtype=torch.bool),
    )  # fmt: skip
    with pytest.raises(ValueError, match="path-major"):
        Paths(steps, torch.tensor([1, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        Paths(steps, torch.tensor([0, 0]))
    with pytest.raises(ValueError, match="integers"):
        Paths(steps, torch.tensor([0.0, 0.0, 1.0]))
    with pytest.raises(TypeError, match="Paths"):
        TDCritic(MLP(1, (4,), 1)).fit(steps)


def test_state_search_finds_the_best_state_of_a_known_value_within_the_box():
    centre = torch.tensor([0.25, -0.1], dtype=torch.float64)

    def value(state):  # peak at `centre`, inside the box of every state below
        return -(state[:, :2] - centre).square().sum(-1)

    state = torch.tensor([[0.0, 0.0, 7.0], [0.3, -0.3, 7.0]], dtype=torch.float64)
    search = StateSearch(
        width=0.5,
        bound=1.0,
        action_size=2,
        candidates=256,
        rounds=4,
        generator=torch.Generator().manual_seed(0),
    )
    action = search(state, None, value)
    torch.testing.assert_close(state[:, :2] + action, centre.expand(2, 2), atol=0.02, rtol=0)
    # a small bound keeps the direction to the target and scales the step down to it
    small = StateSearch(
        width=0.5,
        bound=0.05,
        action_size=2,
        candidates=256,
        rounds=4,
        generator=torch.Generator().manual_seed(0),
    )
    step = small(state, None, value)
    assert torch.allclose(step.abs().amax(-1), torch.tensor(0.05, dtype=torch.float64))
    direction = (centre - state[:, :2]) / (centre - state[:, :2]).norm(dim=-1, keepdim=True)
    cosine = (step / step.norm(dim=-1, keepdim=True) * direction).sum(-1)
    assert bool((cosine > 0.99).all())


def test_state_search_rejects_infeasible_candidates():
    def value(state):  # higher to the right
        return state[:, 0]

    def feasible(state, target):  # a wall at x = 0.1
        return target[..., 0] < 0.1

    state = torch.zeros(3, 1, dtype=torch.float64)
    search = StateSearch(
        width=1.0,
        bound=1.0,
        action_size=1,
        candidates=64,
        feasible=feasible,
        generator=torch.Generator().manual_seed(1),
    )
    action = search(state, None, value)
    assert bool((action[:, 0] < 0.1).all()) and bool((action[:, 0] > 0.0).all())
    free = StateSearch(
        width=1.0,
        bound=1.0,
        action_size=1,
        candidates=64,
        generator=torch.Generator().manual_seed(1),
    )
    assert bool((free(state, None, value)[:, 0] > 0.5).all())


def fully_checked_search(search, state, value, feasible):
    """StateSearch's choice written the plain way: every candidate of every round checked,
    an infeasible one valued below every feasible one (same draws as the search; equal
    values ranked in candidate order).  The
    step toward a target is scaled along the line or clipped per coordinate (``step``);
    a candidate is valued at its target or where its step ends (``score``) and checked to
    the target only for a line step valued at the target (else the step itself); the
    lattice ``{−1, 0, 1}^n · bound`` comes first in round one."""
    b, n = state.shape[0], search.action_size
    here, width = state[:, :n], search.width.to(state)

    def step(d):
        if search.step == "box":
            return d.clamp(-search.bound, search.bound)
        return d * (search.bound / d.abs().amax(-1, keepdim=True).clamp_min(1e-12)).clamp_max(1)

    offsets, values, mean, std = [], [], None, None
    for round_ in range(search.rounds):
        if round_ == 0 and search.lattice:
            levels = torch.tensor([-1.0, 0.0, 1.0], dtype=state.dtype)
            grid = torch.cartesian_prod(*[levels] * n)
            grid = (grid[grid.abs().amax(1) > 0] * search.bound / width).clamp(-1, 1)
            count = max(search.candidates - grid.shape[0], 0)
            u = torch.cat([grid.expand(b, -1, -1), search._draw(b, mean, std, state, count)], 1)
        else:
            u = search._draw(b, mean, std, state, search.candidates)
        target = here[:, None] + u * width
        end = here[:, None] + step(target - here[:, None])
        judged = end if search.score == "step" else target
        checked = target if (search.step, search.score) == ("line", "target") else end
        v = value(judged.reshape(-1, n)).reshape(b, -1)
        v = torch.where(feasible(state, checked), v, v - 2 * (abs(search.goal_value) + 1) * 1e6)
        offsets.append(u)
        values.append(v)
        pool, pool_value = torch.cat(offsets, 1), torch.cat(values, 1)
        order = torch.sort(pool_value, dim=1, descending=True, stable=True).indices
        top = order[:, : max(2, int(search.elite * pool.shape[1]))]
        chosen = pool.gather(1, top[..., None].expand(-1, -1, n))
        mean, std = chosen.mean(1), chosen.std(1).clamp_min(1e-3)
    best = pool[torch.arange(b), pool_value.argmax(1)]
    return step(here + best * width - here)


@pytest.mark.parametrize(
    "options",
    [{}, {"step": "box"}, {"score": "step"}, {"step": "box", "score": "step", "lattice": True}],
)
def test_state_search_checks_lazily_and_chooses_as_if_it_checked_every_candidate(options):
    centre = torch.tensor([0.4, 0.4], dtype=torch.float64)

    def value(state):  # the peak lies behind a wall at x = 0.2 for most states
        return -(state[:, :2] - centre).square().sum(-1)

    checked = []

    def feasible(state, target):
        checked.append(target.shape[0] * target.shape[1])
        return (target[..., 0] < 0.2) | (state[:, None, 0] > 0.2)

    state = (torch.rand(200, 2, generator=torch.Generator().manual_seed(3)) - 0.5).double()
    kw = dict(width=0.5, bound=0.1, action_size=2, candidates=64, rounds=3, **options)
    lazy = StateSearch(**kw, feasible=feasible, generator=torch.Generator().manual_seed(4))
    action = lazy(state, None, value)
    lazy_checks = sum(checked)
    plain = StateSearch(**kw, generator=torch.Generator().manual_seed(4))
    expected = fully_checked_search(plain, state, value, feasible)
    torch.testing.assert_close(action, expected, rtol=0, atol=0)
    # far fewer checks than candidates (200 states x 192 candidates)
    assert lazy_checks < 0.3 * 200 * 3 * 64
    behind = state[:, 0] < 0.1
    assert bool((state[behind, 0] + action[behind, 0] < 0.2).all())


def test_state_search_refuses_an_unknown_step_or_score():
    with pytest.raises(ValueError, match="unknown step 'diagonal'"):
        StateSearch(width=1.0, bound=0.1, action_size=2, step="diagonal")
    with pytest.raises(ValueError, match="unknown score 'best'"):
        StateSearch(width=1.0, bound=0.1, action_size=2, score="best")


def test_state_search_values_terminal_candidates_as_the_goal():
    search = StateSearch(
        width=1.0,
        bound=1.0,
        action_size=1,
        candidates=64,
        terminal=lambda s: s[:, 0] < -0.8,
        goal_value=100.0,
        generator=torch.Generator().manual_seed(2),
    )
    action = search(torch.zeros(1, 1), None, lambda s: s[:, 0])  # the value prefers +x
    assert float(action[0, 0]) < -0.8


def test_state_search_rejects_bad_settings():
    with pytest.raises(ValueError, match="elite"):
        StateSearch(width=1.0, bound=1.0, action_size=1, elite=0.0)
    with pytest.raises(ValueError, match="width"):
        StateSearch(width=-1.0, bound=1.0, action_size=1)
    with pytest.raises(ValueError, match="evaluator"):
        StateSearch(width=1.0, bound=1.0, action_size=1)(torch.zeros(1, 1))


def test_td_critic_rejects_bad_input():
    with pytest.raises(ValueError, match="one output"):
        TDCritic(MLP(2, (4,), 2))
    with pytest.raises(ValueError, match="lam"):
        TDCritic(MLP(2, (4,), 1), lam=1.5)
    with pytest.raises(ValueError, match="path-major"):
        lambda_returns(
            torch.zeros(2), torch.zeros(2, dtype=torch.bool), torch.tensor([1, 0]), G, 0.5
        )
    assert math.isnan(
        TDCritic(MLP(1, (4,), 1)).td_error(
            Transitions(
                *(torch.zeros(0, 1),) * 2,
                torch.zeros(0),
                torch.zeros(0, 1),
                *(torch.zeros(0, dtype=torch.bool),) * 3,
            )
        )
    )
