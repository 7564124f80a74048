"""The blocks of the modular controller architecture (thesis chapter 6, Fig 6.1).

Every block is a :class:`~torchfuzzy.function.Function` or wraps one, and works on batched
tensors: a state ``(B, state_size)``, an action ``(B, action_size)``.  Nothing here knows
the arm: any plant that maps a batch of states and actions to next states fits
(``arm_env.control.plant.ArmPlant`` is the arm's).

- :class:`Plant`: ``(state, action) → next state`` (and whether the episode terminated);
  the real plant, or a *fixed model* (a copy of the simulator) of it.
- :class:`AdaptiveModel`: a plant model learnt online from the plant's transitions.
- :class:`Policy`: ``state → action`` through any Function (the actor's reflex).
- :class:`Evaluator`: ``state → value`` through any Function (the critic).
- :class:`Rewarder`: ``(state, action, step) → reward``.
- :class:`BoxSearch`: an *optimiser*: the action whose predicted next state the evaluator
  values most, among candidates in the box of admissible actions.
- :class:`StateSearch`: an *optimiser* by action evolution (§8.3.1–8.3.2): the state the
  evaluator values most in a box around the current one, reached by action deduction.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from torchfuzzy._validation import check_finite, check_size, choose
from torchfuzzy.function import Function
from torchfuzzy.records import TensorRecord


@dataclass
class PlantStep(TensorRecord):
    """What a plant (or model) reports for a batch of transitions.

    Attributes:
        next_state: ``(B, state_size)``.
        terminated: ``(B,)`` bool, the episode ended in a terminal state (the goal).
        info: extra per-transition tensors the plant knows (e.g. ``blocked``).
    """

    next_state: Tensor
    terminated: Tensor
    info: dict[str, Tensor] = field(default_factory=dict)


class Plant(Function):
    """A batched plant or plant model: a Function from ``cat([state, action], -1)`` to the
    next state.  Subclasses implement :meth:`transition`.

    Args:
        state_size: size of a state vector.
        action_size: size of an action vector.
    """

    def __init__(self, state_size: int, action_size: int) -> None:
        super().__init__(check_size(state_size, "state_size") + action_size, state_size)
        self.state_size = state_size
        self.action_size = check_size(action_size, "action_size")

    def transition(self, state: Tensor, action: Tensor) -> PlantStep:
        raise NotImplementedError

    def forward_flat(self, x: Tensor) -> Tensor:
        return self.transition(x[:, : self.state_size], x[:, self.state_size :]).next_state

    def check_pair(self, state: Tensor, action: Tensor) -> None:
        if state.dim() != 2 or state.shape[1] != self.state_size:
            raise ValueError(
                f"state must have shape (B, {self.state_size}), got {tuple(state.shape)}"
            )
        if action.shape != (state.shape[0], self.action_size):
            raise ValueError(
                f"action must have shape ({state.shape[0]}, {self.action_size}), got "
                f"{tuple(action.shape)}"
            )


class AdaptiveModel(Plant):
    r"""A plant model learnt online: :math:`\hat s' = s + f([s, a])` with ``f`` any
    differentiable Function (an :class:`~torchfuzzy.mlp.MLP` by default use), trained by
    :meth:`learn` on the plant's own ``(state, action, next_state)`` data.

    Args:
        function: ``f``, ``in_features = state_size + action_size``,
            ``out_features = state_size``.
        state_size, action_size: as :class:`Plant`.
        lr: Adam learning rate.
        terminated: optional ``state → (B,) bool`` for predicted states (default: never).
        delta: how a next state differs from a state, ``(state, next_state) → (B, S)``
            (default ``next_state − state``; angles want it wrapped).
    """

    def __init__(
        self,
        function: Function,
        state_size: int,
        action_size: int,
        lr: float = 1e-3,
        terminated: Callable[[Tensor], Tensor] | None = None,
        delta: Callable[[Tensor, Tensor], Tensor] | None = None,
    ) -> None:
        super().__init__(state_size, action_size)
        self._delta = delta if delta is not None else (lambda state, nxt: nxt - state)
        if function.in_features != state_size + action_size or function.out_features != state_size:
            raise ValueError(
                f"the model's function must map {state_size + action_size} inputs to "
                f"{state_size} outputs, got {function.in_features} → {function.out_features}"
            )
        self.function = function
        self.optimizer = torch.optim.Adam(function.parameters(), lr=lr)
        self._terminated = terminated
        self.last_error = float("nan")

    def transition(self, state: Tensor, action: Tensor) -> PlantStep:
        self.check_pair(state, action)
        nxt = state + self.function(torch.cat([state, action], -1))
        done = (
            self._terminated(nxt)
            if self._terminated is not None
            else torch.zeros(state.shape[0], dtype=torch.bool, device=state.device)
        )
        return PlantStep(next_state=nxt, terminated=done)

    def prediction_error(self, state: Tensor, action: Tensor, next_state: Tensor) -> float:
        """Root-mean-square one-step prediction error on a batch."""
        with torch.no_grad():
            predicted = self.function(torch.cat([state, action], -1))
            return float((predicted - self._delta(state, next_state)).square().mean().sqrt())

    def learn(self, state: Tensor, action: Tensor, next_state: Tensor) -> float:
        """One gradient step on the squared one-step error; returns the RMS error before it
        (the error on data the model had not seen: its online prediction error)."""
        self.check_pair(state, action)
        for name, value in (("state", state), ("action", action), ("next_state", next_state)):
            check_finite(value, name)  # one NaN would poison every parameter
        state, action, next_state = state.detach(), action.detach(), next_state.detach()
        predicted = self.function(torch.cat([state, action], -1))  # learns f alone
        loss = (predicted - self._delta(state, next_state)).square().mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        self.last_error = float(loss.detach().sqrt())
        return self.last_error


class Policy(nn.Module):
    """The actor's policy: ``action = clamp(function(features(state)), low, high)``.

    Args:
        function: any Function from ``features(state)`` to actions.
        low, high: action bounds (scalars or ``(action_size,)``).
        features: ``state → input`` (default: the state itself).
    """

    def __init__(
        self,
        function: Function,
        low: float | Tensor,
        high: float | Tensor,
        features: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        super().__init__()
        self.function, self.features = function, features
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.get_default_dtype()))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.get_default_dtype()))

    def forward(self, state: Tensor) -> Tensor:
        x = state if self.features is None else self.features(state)
        action = self.function(x.to(self.function.dtype)).to(state.dtype)
        return torch.maximum(torch.minimum(action, self.high.to(action)), self.low.to(action))


class Evaluator(nn.Module):
    """The critic: ``value = function(features(state))[..., 0]``.

    Args:
        function: any Function with one output.
        features: ``state → input`` (default: the state itself).
    """

    def __init__(
        self, function: Function, features: Callable[[Tensor], Tensor] | None = None
    ) -> None:
        super().__init__()
        if function.out_features != 1:
            raise ValueError(f"an evaluator's function has one output, got {function.out_features}")
        self.function, self.features = function, features

    def forward(self, state: Tensor) -> Tensor:
        x = state if self.features is None else self.features(state)
        return self.function(x.to(self.function.dtype))[..., 0].to(state.dtype)


class Rewarder(nn.Module):
    """``reward = fn(state, action, step)`` for a batch (``step`` a :class:`PlantStep`)."""

    def __init__(self, fn: Callable[[Tensor, Tensor, PlantStep], Tensor]) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, state: Tensor, action: Tensor, step: PlantStep) -> Tensor:
        return self.fn(state, action, step)


class BoxSearch(nn.Module):
    """An optimiser: for every state, ``candidates`` actions drawn uniformly from the box
    ``[low, high]`` (plus its centre and its corners), each predicted one step ahead by a
    model and valued by an evaluator; the best-valued one is taken (action deduction,
    §8.3.1).  A candidate whose predicted step terminates is valued ``goal_value``.  With
    a ``rewarder`` (a task whose reward is not a goal at the end) a candidate is valued
    ``r(s, a) + γ · V(s')`` — the one-step lookahead of a critic of discounted returns.

    Args:
        low, high: the box (``(action_size,)`` or scalars).
        action_size: actions' size.
        candidates: random candidates per state.
        goal_value: the value of reaching a terminal state.
        rewarder: optional ``(state, action, step) → reward`` of the predicted steps.
        gamma: the discount of ``V(s')`` with a rewarder.
        generator: the random stream.
    """

    def __init__(
        self,
        low: float | Tensor,
        high: float | Tensor,
        action_size: int,
        candidates: int = 64,
        goal_value: float = 100.0,
        rewarder: Callable[[Tensor, Tensor, PlantStep], Tensor] | None = None,
        gamma: float = 1.0,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.action_size = check_size(action_size, "action_size")
        self.candidates = check_size(candidates, "candidates")
        self.goal_value, self.generator = float(goal_value), generator
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
        self.rewarder, self.gamma = rewarder, float(gamma)
        low = torch.as_tensor(low, dtype=torch.float64).expand(action_size)
        high = torch.as_tensor(high, dtype=torch.float64).expand(action_size)
        corners = torch.cartesian_prod(*[torch.tensor([0.0, 1.0])] * action_size)
        corners = corners.reshape(-1, action_size)
        self.register_buffer("low", low.clone())
        self.register_buffer("high", high.clone())
        fixed = torch.cat([torch.full((1, action_size), 0.5, dtype=torch.float64), corners])
        self.register_buffer("fixed", fixed)  # box coordinates in [0, 1]

    def forward(self, state: Tensor, model: Plant, evaluator: Evaluator) -> Tensor:
        b = state.shape[0]
        u = torch.rand(
            b, self.candidates, self.action_size, generator=self.generator, dtype=torch.float64
        ).to(state.device)
        u = torch.cat([self.fixed.to(state.device).expand(b, -1, -1), u], 1)  # (B, K, n)
        low, high = self.low.to(state.device), self.high.to(state.device)
        actions = (low + u * (high - low)).to(state.dtype)
        k = actions.shape[1]
        states = state[:, None].expand(b, k, state.shape[1]).reshape(b * k, -1)
        with torch.no_grad():
            predicted = model.transition(states, actions.reshape(b * k, -1))
            value = evaluator(predicted.next_state)
            value = torch.where(predicted.terminated, self.goal_value, value)
            if self.rewarder is not None:
                flat = actions.reshape(b * k, -1)
                value = self.rewarder(states, flat, predicted).to(value) + self.gamma * value
            value = value.reshape(b, k)
        best = value.argmax(1)
        return actions[torch.arange(b, device=state.device), best]


def _ranking(value: Tensor) -> Tensor:
    """Indices of each row from best to worst, equal values in index order."""
    return torch.sort(value, dim=1, descending=True, stable=True).indices


#: how :class:`StateSearch` steps toward its target
SEARCH_STEPS = {
    "line": "scaled along the straight line to the target",
    "box": "clipped per coordinate: the whole step box",
}
#: what :class:`StateSearch` values a candidate by
SEARCH_SCORES = {"target": "the candidate target", "step": "the state the step reaches"}


class StateSearch(nn.Module):
    r"""Action evolution with action deduction (thesis §8.3.1–8.3.2): for every state, a
    batched search for the *target state* of highest value in a box around it; the action
    is the difference between target and state, scaled down to the action bound.

    A state's first ``action_size`` entries are what an action moves (the joint angles; the
    rest, a goal for instance, is carried along).  Candidates are drawn uniformly in the box
    ``state ± width``; with ``rounds > 1`` each later round draws from a normal fitted to the
    ``elite`` best of all candidates so far (a cross-entropy search), clamped to the box.
    The best candidate ever drawn is the target — the search always moves, since a
    controller that stays where it is stays there for good.  With ``width`` above the action
    bound the search looks past the next step and can leap across the dips between the
    nodes of a clustering critic (Fig 8.29); the arm then moves the first part of the way.

    The action is ``d · min(1, bound / max_j |d_j|)`` for ``d = difference(target, state)``
    (``step="line"``): scaled rather than clipped per joint, so that the arm moves along the
    straight line to the target, the line ``feasible`` checked.  ``step="box"`` clips every
    coordinate to ``±bound`` instead — the whole step box, every joint at full step where
    the target is farther — and checks the step itself.  ``score="step"`` values each
    candidate by the state the step actually reaches rather than by the target (then the
    step is what ``feasible`` checks); ``lattice=True`` puts the lattice ``{−1, 0, 1}^n ·
    bound`` of steps first among every state's first-round candidates (the random draws
    fill the rest of the ``candidates``), so that the corners and edges of the step box,
    where full steps end, are always among them.

    Args:
        width: the box's half-width, a scalar or ``(action_size,)``.
        bound: the largest action per coordinate (the plant's step size).
        action_size: how many leading state entries an action moves.
        candidates: candidates per state and round.
        rounds: search rounds (1: random search).
        elite: share of the candidates that fit the next round's normal.
        feasible: optional ``(state (B, S), target (B, K, action_size)) → (B, K)`` bool; an
            infeasible candidate (its straight move collides, say) is never chosen unless no
            candidate of its state is feasible.
        terminal: optional ``states (N, S) → (N,)`` bool; a terminal candidate is valued
            ``goal_value``.
        step: ``"line"`` (scaled along the line to the target) or ``"box"`` (clipped per
            coordinate).
        score: ``"target"`` (value the target) or ``"step"`` (value where the step ends).
        lattice: the lattice of steps among the first round's candidates.
        difference: ``(target, state) → d`` (default ``target − state``; angles want it
            wrapped), both ``(..., action_size)``.
        goal_value: see ``terminal``.
        generator: the random stream.
    """

    needs_model = False  # action deduction stands in for the model

    def __init__(
        self,
        width: float | Tensor,
        bound: float,
        action_size: int,
        candidates: int = 64,
        rounds: int = 1,
        elite: float = 0.1,
        feasible: Callable[[Tensor, Tensor], Tensor] | None = None,
        terminal: Callable[[Tensor], Tensor] | None = None,
        difference: Callable[[Tensor, Tensor], Tensor] | None = None,
        goal_value: float = 100.0,
        generator: torch.Generator | None = None,
        step: str = "line",
        score: str = "target",
        lattice: bool = False,
    ) -> None:
        super().__init__()
        choose(step, SEARCH_STEPS, "step")
        choose(score, SEARCH_SCORES, "score")
        self.step, self.score, self.lattice = step, score, bool(lattice)
        self.action_size = check_size(action_size, "action_size")
        self.candidates = check_size(candidates, "candidates")
        self.rounds = check_size(rounds, "rounds")
        if not 0 < elite <= 1:
            raise ValueError(f"elite must lie in (0, 1], got {elite}")
        if not bound > 0:
            raise ValueError(f"bound must be positive, got {bound}")
        width = torch.as_tensor(width, dtype=torch.float64).expand(action_size).clone()
        if not bool((width > 0).all()):
            raise ValueError(f"width must be positive, got {width.tolist()}")
        self.register_buffer("width", width)
        self.bound, self.elite = float(bound), float(elite)
        self.feasible, self.terminal, self.goal_value = feasible, terminal, float(goal_value)
        self.difference = difference if difference is not None else (lambda t, s: t - s)
        self.generator = generator

    def _draw(
        self, b: int, mean: Tensor | None, std: Tensor | None, like: Tensor, count: int
    ) -> Tensor:
        shape = (b, count, self.action_size)
        if mean is None:  # uniform in the box, as offsets in [-1, 1]
            u = torch.rand(shape, generator=self.generator, dtype=torch.float64) * 2 - 1
        else:
            z = torch.randn(shape, generator=self.generator, dtype=torch.float64)
            u = (mean[:, None].cpu() + std[:, None].cpu() * z).clamp(-1, 1)
        return u.to(device=like.device, dtype=like.dtype)

    def _move(self, here: Tensor, target: Tensor) -> Tensor:
        """The step toward ``target`` ``(..., n)`` from ``here`` (broadcast), within the
        bound: scaled along the line (``step="line"``) or clipped per coordinate."""
        d = self.difference(target, here)
        if self.step == "box":
            return d.clamp(-self.bound, self.bound)
        return d * (self.bound / d.abs().amax(-1, keepdim=True).clamp_min(1e-12)).clamp_max(1.0)

    def _judged(self, here: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """The states a candidate is valued at and checked to: the target, or where the step
        ends (``score="step"``); the step itself wherever it is not the line's first part."""
        if self.step == "line" and self.score == "target":
            return target, target
        end = here + self._move(here, target)
        return (end if self.score == "step" else target), end

    def _value(self, state: Tensor, target: Tensor, evaluator) -> Tensor:
        b, k, n = target.shape
        rest = state[:, None, n:].expand(b, k, state.shape[1] - n)
        full = torch.cat([target, rest], -1).reshape(b * k, -1)
        value = evaluator(full).reshape(b, k)
        if self.terminal is not None:
            value = torch.where(self.terminal(full).reshape(b, k), self.goal_value, value)
        return value

    def _top(self, state, here, width, pool, value, status, need: int) -> Tensor:
        """The ``need`` best candidates of each state, ``(B, need)`` pool indices, where an
        infeasible candidate loses to every feasible one.  Feasibility is checked lazily and
        recorded in ``status`` (0 unknown, 1 feasible, −1 infeasible): only the candidates
        that reach the top are checked, until the top holds no unknown one.  That is exactly
        the top of the fully checked pool — an unchecked candidate outside the top would
        rank lower still once checked — at a few checks per state instead of one per
        candidate (the check, a continuous-collision move, costs more than the critic)."""
        penalty = 2 * (abs(self.goal_value) + 1) * 1e6
        depth = need  # how deep into its ranking an unresolved state is checked: doubles
        while True:
            ranked = value if self.feasible is None else value.where(status >= 0, value - penalty)
            # ties (box steps clipped to the same corner value the same) go to the earlier
            # candidate, the same order as a full check's: argmax and the stable sort agree
            top = ranked.argmax(1)[:, None] if need == 1 else _ranking(ranked)[:, :need]
            if self.feasible is None:
                return top
            unresolved = (status.gather(1, top) == 0).any(1)
            if not bool(unresolved.any()):
                return top
            # check every unknown candidate among the unresolved states' `depth` best, so
            # that a state whose best candidates all collide takes log(K) rounds, not K
            states = unresolved.nonzero().squeeze(1)
            deep = _ranking(ranked[states])[:, :depth]
            unknown = status[states].gather(1, deep) == 0
            rows, cols = unknown.nonzero(as_tuple=True)
            rows, index = states[rows], deep[rows, cols]
            _, checked = self._judged(here[rows], here[rows] + pool[rows, index] * width)
            ok = self.feasible(state[rows], checked[:, None])[:, 0]
            status[rows, index] = torch.where(ok, 1, -1).to(status.dtype)
            depth *= 2

    #: the most coordinates whose whole lattice ``{−1, 0, 1}^n`` is searched (26 steps for
    #: three); beyond, its corners and face centres only (:meth:`_steps_lattice`)
    FULL_LATTICE = 3

    def _steps_lattice(self, like: Tensor, width: Tensor) -> Tensor:
        """``(L, n)`` the lattice ``{−1, 0, 1}^n · bound`` without 0, in box units: the step
        box's corners, edge midpoints and face centres (26 for three joints).  It grows as
        ``3^n``: beyond :attr:`FULL_LATTICE` coordinates only the corners (``2^n``: every
        joint at full step, where the box step ends when the target is far) and the face
        centres (``2n``: one joint alone) are kept — 42 for five joints instead of 242,
        fewer than the search's 64 candidates, so that random draws still fill the rest."""
        n = self.action_size
        levels = torch.tensor([-1.0, 0.0, 1.0], dtype=like.dtype, device=like.device)
        if n <= self.FULL_LATTICE:
            points = torch.cartesian_prod(*[levels] * n).reshape(-1, n)
            points = points[points.abs().amax(1) > 0]
        else:
            corners = torch.cartesian_prod(*[levels[[0, 2]]] * n).reshape(-1, n)
            faces = torch.cat([torch.eye(n), -torch.eye(n)]).to(like)
            points = torch.cat([corners, faces])
        return (points * self.bound / width).clamp(-1, 1)

    @torch.no_grad()
    def forward(self, state: Tensor, model=None, evaluator=None) -> Tensor:
        if evaluator is None:
            raise ValueError("StateSearch needs an evaluator")
        if state.dim() != 2 or state.shape[1] < self.action_size:
            raise ValueError(
                f"state must have shape (B, S) with S >= action_size = {self.action_size}, "
                f"got {tuple(state.shape)}"
            )
        b, n = state.shape[0], self.action_size
        here = state[:, :n]
        width = self.width.to(state)
        pool = state.new_zeros(b, 0, n)  # candidates so far, in box units
        value = state.new_zeros(b, 0)
        status = torch.zeros(b, 0, dtype=torch.int8, device=state.device)
        mean = std = None
        for round_ in range(self.rounds):
            if round_ == 0 and self.lattice:  # the lattice, and random draws for the rest
                lattice = self._steps_lattice(state, width).expand(b, -1, -1)
                count = max(self.candidates - lattice.shape[1], 0)
                u = torch.cat([lattice, self._draw(b, mean, std, state, count)], 1)
            else:
                u = self._draw(b, mean, std, state, self.candidates)  # (B, K, n) in box units
            pool = torch.cat([pool, u], 1)
            judged, _ = self._judged(here[:, None], here[:, None] + u * width)
            value = torch.cat([value, self._value(state, judged, evaluator)], 1)
            status = torch.cat([status, status.new_zeros(b, u.shape[1])], 1)
            if round_ == self.rounds - 1:
                break
            elite = self._top(state, here, width, pool, value, status,
                              max(2, int(self.elite * pool.shape[1])))  # fmt: skip
            chosen = pool.gather(1, elite[..., None].expand(-1, -1, n))
            mean, std = chosen.mean(1), chosen.std(1).clamp_min(1e-3)
        best = pool[torch.arange(b, device=state.device), self._top(
            state, here, width, pool, value, status, 1)[:, 0]]  # fmt: skip
        return self._move(here, here + best * width)
