import pytest
import torch

from torchfuzzy import MLP, GaussianFFN, from_rules_text
from torchfuzzy.control import ADHDP, Mocca, Plant, PlantStep, ReplayBuffer, Rewarder, rollout


def tiny_adhdp(form="stable", **kw):
    g = torch.Generator().manual_seed(0)
    actor = MLP(1, (8,), 1, dtype=torch.float64)
    critic = MLP(2, (8,), 1, dtype=torch.float64)
    return ADHDP(actor, critic, 0.1, form=form, generator=g, **kw)


def test_the_actor_gradient_is_dq_da_times_dpi_dtheta():
    adhdp = tiny_adhdp()
    state = torch.tensor([[0.3], [-0.7]], dtype=torch.float64)
    actor_params = list(adhdp.actor.parameters())
    loss = adhdp.actor_loss(state)
    got = torch.autograd.grad(loss, actor_params)
    # by hand: a = π(s) as a leaf, ∂Q/∂a at it, then the chain rule through π alone
    action = adhdp.actor(state).detach().requires_grad_()
    dq_da = torch.autograd.grad(adhdp.q(state, action).sum(), action)[0]  # (B, 1)
    expected = torch.autograd.grad(
        adhdp.actor(state), actor_params, grad_outputs=-dq_da / (adhdp.value_scale * 2)
    )
    for a, b in zip(got, expected):
        torch.testing.assert_close(a, b)


def test_an_actor_step_moves_only_the_actor():
    adhdp = tiny_adhdp(form="paper")
    critic_before = [p.detach().clone() for p in adhdp.critic.parameters()]
    adhdp._step_actor(torch.rand(16, 1, dtype=torch.float64))
    for before, after in zip(critic_before, adhdp.critic.parameters()):
        assert torch.equal(before, after)
    assert all(p.grad is None or not p.grad.any() for p in adhdp.critic.parameters())


@pytest.mark.parametrize("form", ["paper", "stable"])
def test_the_critic_target_stops_at_a_terminal_state_and_bootstraps_past_truncation(form):
    adhdp = tiny_adhdp(form=form, target_noise=0.0)
    state = torch.tensor([[0.1], [0.1]], dtype=torch.float64)
    action = torch.tensor([[0.05], [0.05]], dtype=torch.float64)
    reward = torch.tensor([1.0, 1.0], dtype=torch.float64)
    nxt = torch.tensor([[0.15], [0.15]], dtype=torch.float64)
    # the same step twice: once terminal (the goal), once merely the last of the episode
    terminated = torch.tensor([True, False])
    q = adhdp.q(state, action).detach()
    critic = adhdp.target_critic if form == "stable" else adhdp.critic
    actor = adhdp.target_actor if form == "stable" else adhdp.actor
    next_q = adhdp.q(nxt, actor(nxt), critic).detach()
    loss = adhdp.critic_loss(state, action, reward, nxt, terminated)
    targets = torch.stack([reward[0], reward[1] + adhdp.gamma * next_q[1]])
    expected = ((q - targets) / adhdp.value_scale).square().mean()
    torch.testing.assert_close(loss, expected)
    assert abs(float(next_q[1])) > 1e-6  # the two targets really differ


def test_a_fuzzy_actors_rules_round_trip_to_the_same_actions():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(200, 2, generator=g, dtype=torch.float64) * 2 - 1
    actor = GaussianFFN(2, 6, 2, dtype=torch.float64).initialize(x, generator=g)
    with torch.no_grad():
        actor.consequents.copy_(torch.randn(6, 2, generator=g, dtype=torch.float64))
    adhdp = ADHDP(actor, MLP(4, (8,), 1, dtype=torch.float64), 0.1)
    text = actor.rules_text(input_names=["sin_q1", "cos_q1"], output_names=["dq1", "dq2"])
    reloaded = ADHDP(from_rules_text(text, dtype=torch.float64), MLP(4, (8,), 1), 0.1)
    torch.testing.assert_close(reloaded.actor(x), adhdp.actor(x), rtol=0, atol=1e-6)


class Line(Plant):
    """One joint on a line: ``x' = x + a``, the goal within 0.05 of 0.3."""

    def __init__(self):
        super().__init__(1, 1)

    def transition(self, state, action):
        nxt = state + action
        return PlantStep(nxt, (nxt[:, 0] - 0.3).abs() < 0.05, {})


def line_reward(state, action, step):  # progress towards the goal, a bonus on reaching it
    progress = (state[:, 0] - 0.3).abs() - (step.next_state[:, 0] - 0.3).abs()
    return 10 * progress + 10.0 * step.terminated


def test_adhdp_learns_a_one_joint_reaching_task():
    # the stable form; the paper form (one update per control step, no replay) moves its
    # actor too slowly for a unit-test budget (train/adhdp.py reports both on the arm)
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    adhdp = ADHDP(
        MLP(1, (16,), 1, dtype=torch.float64),
        MLP(2, (32,), 1, dtype=torch.float64),
        0.1,
        form="stable",
        gamma=0.9,
        value_scale=10.0,
        actor_lr=1e-3,
        critic_lr=3e-3,
        updates=2,
        warmup=100,
        generator=g,
    )
    plant = Line()
    controller = Mocca(
        plant=plant, policy=adhdp.behaviour, rewarder=Rewarder(line_reward), learner=adhdp
    )
    for _ in range(60):
        start = torch.rand(64, 1, generator=g, dtype=torch.float64) * 2 - 1
        controller.run("exploitation", start, 25)
    test = torch.linspace(-1, 1, 41, dtype=torch.float64)[:, None]
    test = test[(test[:, 0] - 0.3).abs() >= 0.05]
    with torch.no_grad():
        done = rollout(adhdp.actor, plant, test, 25)
    success = float(done.terminated.any(0).double().mean())
    assert success >= 0.9, success


def test_replay_buffer_keeps_the_last_transitions_and_round_trips():
    buffer = ReplayBuffer(5)
    buffer.add({"x": torch.arange(3.0)[:, None], "r": torch.arange(3.0)})
    buffer.add({"x": torch.arange(3.0, 7.0)[:, None], "r": torch.arange(3.0, 7.0)})
    assert len(buffer) == 5
    assert sorted(buffer.fields["x"][:, 0].tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    sample = buffer.sample(100, torch.Generator().manual_seed(0))
    assert torch.equal(sample["x"][:, 0], sample["r"])  # rows stay together
    assert set(sample["r"].tolist()) <= {2.0, 3.0, 4.0, 5.0, 6.0}
    copy = ReplayBuffer(5)
    copy.load_state_dict(buffer.state_dict())
    assert torch.equal(copy.fields["x"], buffer.fields["x"]) and copy.position == buffer.position
    with pytest.raises(ValueError, match="fields"):
        buffer.add({"x": torch.zeros(1, 1)})
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(3).sample(1)


def test_adhdp_rejects_bad_settings():
    with pytest.raises(ValueError, match="form"):
        tiny_adhdp(form="fast")
    with pytest.raises(ValueError, match="critic takes"):
        ADHDP(MLP(1, (4,), 1), MLP(1, (4,), 1), 0.1)
    with pytest.raises(ValueError, match="rewarder"):
        adhdp = tiny_adhdp()
        state = torch.zeros(2, 1, dtype=torch.float64)
        adhdp.observe(torch.arange(2), state, state, PlantStep(state, torch.zeros(2, dtype=bool)))
