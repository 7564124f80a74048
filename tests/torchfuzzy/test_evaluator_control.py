"""The headline pipeline as a library (``torchfuzzy.control.critics``), on a plant that is
not the arm: a point on a line that moves by its action, the goal at ``x ≥ 3``."""

import math
from dataclasses import replace

import pytest
import torch

from torchfuzzy import MLP
from torchfuzzy.control import (
    EvaluatorControl,
    Paths,
    PlantStep,
    SinglePassConfig,
    SinglePassCritic,
    StateSearch,
    TDConfig,
    TDCritic,
    dream,
    graph_continuation,
    learn_by_dreaming,
    rollout,
    train_td,
)
from torchfuzzy.control.blocks import Plant

G, STEP, GOAL = 0.9, 0.5, 3.0


class Line(Plant):
    """``x' = x + a`` (``|a| ≤ 0.5``), terminal at ``x ≥ 3``; a wall stops it below −2."""

    def __init__(self):
        super().__init__(1, 1)

    def transition(self, state, action):
        nxt = (state + action.clamp(-STEP, STEP)).clamp_min(-2.0)
        return PlantStep(next_state=nxt, terminated=nxt[:, 0] >= GOAL)


def _search(generator=None, width=1.0):
    return StateSearch(
        width=width, bound=STEP, action_size=1, candidates=32, rounds=2,
        terminal=lambda s: s[:, 0] >= GOAL, generator=generator,
    )  # fmt: skip


def _walks(starts):
    """Paths walking right at full speed from each start to the goal."""
    state = torch.tensor(starts, dtype=torch.float64)[:, None]
    return Paths.from_rollout(rollout(lambda s: torch.full_like(s, STEP), Line(), state, 20))


def _exact(state):
    k = torch.ceil((GOAL - state[:, 0]) / STEP).clamp_min(0)
    return 100 * G**k


def test_single_pass_values_are_the_discounted_steps_to_the_goal():
    paths = _walks([0.0, 1.0])
    critic = SinglePassCritic(1, SinglePassConfig(variant="plain", radius=0.01, sigma=0.01,
                                                  gamma=G))  # fmt: skip
    info = critic.fit(paths)
    assert info["samples"] == critic.samples == paths.transitions.state.shape[0] + 2
    states = paths.transitions.state
    torch.testing.assert_close(critic(states), _exact(states), rtol=0, atol=1e-6)


def test_ant_q_continues_a_path_from_the_better_node_it_meets():
    # a path that ends short (at 1.0, valued 0) crosses the states of one that reaches the goal
    short = _walks([0.0]).select(torch.tensor([True]))
    t = short.transitions
    keep = t.next_state[:, 0] <= 1.0
    short = Paths(t[keep].replace(terminated=torch.zeros(int(keep.sum()), dtype=torch.bool)),
                  short.path[keep])  # fmt: skip
    reaching = _walks([0.25])
    both = Paths.cat([short, reaching])
    plain = SinglePassCritic(1, SinglePassConfig(variant="biased", radius=0.3, sigma=0.05,
                                                 gamma=G))  # fmt: skip
    antq = SinglePassCritic(1, SinglePassConfig(variant="antq", radius=0.3, sigma=0.05,
                                                gamma=G))  # fmt: skip
    plain.fit(both)
    info = antq.fit(both)
    x = torch.tensor([[0.0]], dtype=torch.float64)
    assert float(antq(x)) > float(plain(x)) + 5  # the short path's start learnt its way on
    assert info["antq_sweeps"] >= 1 and info["antq_raised"] > 0


def test_graph_continuation_reaches_the_fixed_point_of_the_moves():
    # 0 → 1 → 2 (worth 100) and a cycle 3 ↔ 4 joined to 1; node 5 has no move
    values = torch.tensor([0.0, 0.0, 100.0, 0.0, 0.0, 7.0], dtype=torch.float64)
    source = torch.tensor([0, 1, 3, 4, 3])
    target = torch.tensor([1, 2, 4, 3, 1])
    steps = torch.tensor([0.5, 1.0, 1.0, 1.0, 2.0], dtype=torch.float64)
    out, sweeps = graph_continuation(values, source, target, steps, gamma=G)
    expected = torch.tensor([100 * G**1.5, 100 * G, 100, 100 * G**3, 100 * G**4, 7.0],
                            dtype=torch.float64)  # fmt: skip
    torch.testing.assert_close(out, expected, rtol=1e-15, atol=0)
    assert sweeps == 4  # three sweeps raise (the longest chain, 4 → 3 → 1 → 2), one settles
    none, sweeps = graph_continuation(values, source[:0], target[:0], steps[:0], gamma=G)
    assert torch.equal(none, values) and sweeps == 1
    with pytest.raises(ValueError, match="positive"):
        graph_continuation(values, source, target, torch.zeros(5, dtype=torch.float64))
    with pytest.raises(ValueError, match="join nodes 0"):
        graph_continuation(values, source + 2, target, steps)
    with pytest.raises(ValueError, match="shape"):
        graph_continuation(values, source, target, steps[:3])
    with pytest.raises(ValueError, match="steps contains NaN"):
        graph_continuation(values, source, target, steps.clone().fill_(math.nan))


def _line_moves(states):
    """The line's moves between node states at most one step apart, in fractional steps."""
    x = states[:, 0]
    far = (x[None, :] - x[:, None]).abs() / STEP
    source, target = ((far > 0) & (far <= 1)).nonzero(as_tuple=True)
    return source, target, far[source, target]


def test_graph_continuation_values_a_slow_path_by_its_length_not_its_steps():
    # a path walked at half speed: its step counts are twice the steps a state needs
    state = torch.tensor([[0.0]], dtype=torch.float64)
    slow = Paths.from_rollout(rollout(lambda s: torch.full_like(s, STEP / 2), Line(), state, 20))
    config = SinglePassConfig(variant="antq", radius=0.01, sigma=0.01, bias=0.0, gamma=G)
    antq = SinglePassCritic(1, config)
    graph = SinglePassCritic(1, replace(config, graph=True), node_moves=_line_moves)
    antq.fit(slow)
    info = graph.fit(slow)
    states = slow.transitions.state
    walked = 100 * G ** (2 * (GOAL - states[:, 0]) / STEP)  # half steps to the goal
    torch.testing.assert_close(antq(states), walked, rtol=1e-12, atol=0)
    length = 100 * G ** ((GOAL - states[:, 0]) / STEP)  # the path's length in whole steps
    torch.testing.assert_close(graph(states), length, rtol=1e-12, atol=0)
    assert info["graph_moves"] > 0 and info["graph_sweeps"] > 1 and info["graph_raised"] > 0.5
    with pytest.raises(ValueError, match="node_moves"):
        SinglePassCritic(1, replace(config, graph=True))
    with pytest.raises(ValueError, match="Ant-Q"):
        SinglePassConfig(variant="biased", graph=True)


def test_wall_and_trap_nodes_pull_the_value_down_and_walls_are_drawn_afresh_each_fit():
    drawn = []

    def walls(count, generator):  # forbidden states on the paths' way
        x = torch.rand(count, 1, generator=generator, dtype=torch.float64) * 0.1 + 1.45
        drawn.append(x)
        return x

    config = SinglePassConfig(variant="antq", radius=0.3, sigma=0.3, gamma=G, walls=3,
                              wall_sigma=0.05)  # fmt: skip
    critic = SinglePassCritic(1, config, wall_states=walls)
    free = SinglePassCritic(1, replace(config, walls=0))
    g = torch.Generator().manual_seed(0)
    info = critic.fit(_walks([0.0]), generator=g)
    free.fit(_walks([0.0]))
    assert info["wall_nodes"] == 3 and len(drawn) == 1
    assert bool((critic(drawn[0]) < 0.6 * free(drawn[0])).all())
    trap = torch.tensor([[0.5]], dtype=torch.float64)
    before = float(critic(trap))
    info = critic.learn(traps=trap, generator=g)
    assert info["trap_nodes"] == 1 and len(drawn) == 2  # refit: new walls
    assert float(critic(trap)) < 0.6 * before
    info = critic.fit(_walks([0.0]), generator=g)  # afresh: the trap is forgotten
    assert "trap_nodes" not in info
    assert float(critic(trap)) == pytest.approx(before)


def test_single_pass_refuses_bad_settings_and_use_before_fit():
    with pytest.raises(ValueError, match="variant"):
        SinglePassConfig(variant="best")
    with pytest.raises(ValueError, match="gamma"):
        SinglePassConfig(gamma=1.5)
    with pytest.raises(ValueError, match="radius"):
        SinglePassConfig(radius=0.0)
    with pytest.raises(ValueError, match="wall_states"):
        SinglePassCritic(1, SinglePassConfig(walls=2))
    critic = SinglePassCritic(1, SinglePassConfig())
    with pytest.raises(RuntimeError, match="not been fitted"):
        critic(torch.zeros(1, 1))
    with pytest.raises(ValueError, match="end_value"):
        critic.fit(_walks([0.0]), end_value=torch.zeros(3))


def test_evaluator_control_with_the_exact_value_walks_straight_to_the_goal():
    controller = EvaluatorControl(_exact, _search(torch.Generator().manual_seed(0)), Line())
    start = torch.tensor([[-1.0], [0.2]], dtype=torch.float64)
    run = controller.run("exploration", start, 20)
    steps = run.alive.sum(0)
    assert bool(run.terminated.any(0).all())
    assert steps.tolist() == [8, 6]  # ⌈(3 − x) / 0.5⌉: one full step each time
    torch.testing.assert_close(controller.act(start), torch.full((2, 1), STEP, dtype=torch.float64))


def test_dreaming_keeps_the_paths_to_the_goal_and_marks_the_stuck_ends_as_traps():
    def hill(state):  # a false maximum at x = 0 below the true one at the goal
        x = state[:, 0]
        return torch.where(x < 1.0, 50 * torch.exp(-(x**2)), _exact(state))

    g = torch.Generator().manual_seed(0)
    controller = EvaluatorControl(hill, _search(g, width=0.6), Line())
    starts = torch.tensor([[-0.2], [0.1], [2.0], [2.2]], dtype=torch.float64)
    dreamt = dream(controller, lambda count: starts[:count], 4, 15)
    assert dreamt.reached == 0.5
    assert dreamt.paths.n_paths == 2 and bool(dreamt.paths.reached.all())
    assert dreamt.traps.shape == (2, 1) and bool((dreamt.traps.abs() < 0.5).all())


def test_learn_by_dreaming_teaches_the_critic_its_own_paths(capsys):
    g = torch.Generator().manual_seed(0)
    config = SinglePassConfig(variant="antq", radius=0.2, sigma=0.2, gamma=G)
    critic = SinglePassCritic(1, config)
    critic.fit(_walks([2.0]))  # it knows only the last stretch
    controller = EvaluatorControl(critic, _search(g, width=1.0), Line())
    before = critic.samples
    info = learn_by_dreaming(critic, controller, lambda c: torch.rand(c, 1, generator=g,
                             dtype=torch.float64) + 1.5, 2, 8, 10, g)  # fmt: skip
    assert critic.samples > before
    assert set(info) >= {"nodes", "dream_reached_0", "dream_reached_1", "trap_nodes"}
    # captured output is no terminal: one line a round, with the round's figures
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == ["dreaming round 1/2", "dreaming round 2/2"]
    assert f"{info['dream_reached_1']:.1%} of 8 dreams" in lines[1]
    assert f"on {info['nodes']} nodes" in lines[1]
    learn_by_dreaming(critic, controller, lambda c: torch.rand(c, 1, generator=g,
                      dtype=torch.float64) + 1.5, 1, 8, 10, g, show=False)  # fmt: skip
    assert capsys.readouterr().out == ""  # another rank's: silent
    with pytest.raises(ValueError, match="judge with the critic"):
        learn_by_dreaming(critic, EvaluatorControl(_exact, _search(g), Line()),
                          lambda c: torch.zeros(c, 1), 1, 2, 2)  # fmt: skip


def test_td_training_from_its_own_dreams_learns_the_value_and_reaches_the_goal():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    critic = TDCritic(MLP(1, (16,), 1, output="sigmoid", dtype=torch.float64), gamma=G,
                      lam=0.8, lr=1e-2, batch_size=64)  # fmt: skip
    controller = EvaluatorControl(critic, _search(g), Line())
    offline = _walks([-1.5, -0.5, 0.5, 1.5])

    def starts(count):
        return torch.rand(count, 1, generator=g, dtype=torch.float64) * 4.5 - 2.0

    config = TDConfig(epochs=150, online_rounds=4, online_batch=32, online_steps=16,
                      online_epochs=20, epsilon=0.2, bound=STEP)  # fmt: skip
    info = train_td(critic, offline, config, controller, starts, g)
    assert info["td_epochs"] == 150 + 4 * 20 and math.isfinite(info["td_error"])
    grid = torch.linspace(-1.8, 2.9, 30, dtype=torch.float64)[:, None]
    with torch.no_grad():
        error = (critic(grid) - _exact(grid)).abs().mean()
    assert error < 8  # within about one step's worth of value on average
    run = controller.run("exploration", torch.tensor([[-1.0]], dtype=torch.float64), 20)
    assert bool(run.terminated.any())


def test_td_training_refuses_what_it_cannot_learn_from():
    critic = TDCritic(MLP(1, (4,), 1, dtype=torch.float64))
    with pytest.raises(ValueError, match="nothing to learn"):
        train_td(critic, None, TDConfig(online_rounds=0))
    with pytest.raises(ValueError, match="controller"):
        train_td(critic, _walks([0.0]), TDConfig(online_rounds=1))
    with pytest.raises(ValueError, match="epsilon"):
        TDConfig(epsilon=1.5)


def test_the_td_test_error_is_measured_on_rollouts_not_yet_learnt():
    g = torch.Generator().manual_seed(0)
    critic = TDCritic(MLP(1, (8,), 1, output="sigmoid", dtype=torch.float64), gamma=G,
                      lam=0.8, lr=1e-2, batch_size=64)  # fmt: skip
    controller = EvaluatorControl(critic, _search(g), Line())
    learnt: list[torch.Tensor] = []  # the states of every fit so far
    measured: list[tuple[torch.Tensor, int]] = []  # each td_error call: states, fits before
    fit, td_error = critic.fit, critic.td_error

    def recording_fit(paths, **kwargs):
        learnt.append(paths.transitions.state)
        return fit(paths, **kwargs)

    def recording_td_error(transitions):
        measured.append((transitions.state, len(learnt)))
        return td_error(transitions)

    critic.fit, critic.td_error = recording_fit, recording_td_error
    tags: list[str] = []

    class Writer:
        def add_scalar(self, tag, value, step):
            tags.append(tag)

    def starts(count):
        return torch.rand(count, 1, generator=g, dtype=torch.float64) * 4.5 - 2.0

    config = TDConfig(epochs=2, online_rounds=3, online_batch=8, online_steps=6,
                      online_epochs=2, epsilon=0.2, bound=STEP)  # fmt: skip
    train_td(critic, _walks([-1.5, 0.5]), config, controller, starts, g, writer=Writer())
    errors = [tag for tag in tags if tag.startswith("td/td_error")]  # one per td_error call
    tests = [call for call, tag in zip(measured, errors) if tag == "td/td_error_test"]
    assert len(tests) == 3  # one per round
    for states, fits_before in tests:
        # the tested transitions are exactly what the next fit adds to the data: the critic
        # had learnt everything before them, and them not at all
        before, after = learnt[fits_before - 1], learnt[fits_before]
        assert after.shape[0] == before.shape[0] + states.shape[0]
        assert torch.equal(after[: before.shape[0]], before)
        assert torch.equal(after[before.shape[0] :], states)
