"""The evaluation harness: one way to judge every controller (thesis §1.5, §8.2.3).

:func:`evaluate` runs ``trials`` episodes at once from uniformly random collision-free
starts (tip outside the goal cell, drawn from a seeded generator) for at most ``horizon``
control steps: one controller call and one simulator step per control step for all live
trials, through the same :func:`torchfuzzy.control.rollout` every controller runs on.  A
trial ends when the tip enters the goal cell (success) or at the horizon.

With the exact planner (:func:`arm_env.planner.plan`) it also reports which starts can
reach the goal at all and how many steps an optimal controller needs
(:func:`optimal_steps`): a start is a continuous state, not a grid state, so the reference
is one collision-free control step to a grid state of the start's grid cell and the
optimal grid path from there — a path the arm can really take (:func:`planner_controller`
takes it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from arm_env.episode import ArmEpisodes
from arm_env.planner import Plan
from arm_env.plant import ArmPlant, plant_state, split_state
from arm_env.sim import ArmSim, wrap_angle
from torchfuzzy.control import rollout
from torchfuzzy.distributed import World
from torchfuzzy.records import TensorRecord

Controller = Callable[[Tensor], Tensor]  # plant state (B, n + 2) → action (B, n)


#: the harness figures every control script puts at the head of its summary
HEADLINE_KEYS = (
    "success_rate",
    "mean_final_distance",
    "median_final_distance",
    "reachable_fraction",
    "reachable_success_rate",
    "path_ratio",
)


@dataclass
class Evaluation(TensorRecord):
    """Per-trial outcome of :func:`evaluate`.

    Attributes:
        q: ``(N, T + 1, n)`` the state after each control step, ``q[:, 0]`` the start;
            after a trial ends its last state repeats.
        goal: ``(N, 2)`` goal cells.
        steps: ``(N,)`` control steps taken.
        reached: ``(N,)`` the tip entered the goal cell.
        final_distance: ``(N,)`` smoothed obstacle-aware distance at the end (cells).
        start_distance: ``(N,)`` the same at the start.
        path_length: ``(N,)`` joint-space path length ``Σ ‖Δq‖`` (radians).
        blocked_steps: ``(N,)`` steps that stopped at a contact.
        optimal_steps: ``(N,)`` the planner's reference (``inf``: the goal cannot be
            reached), NaN without a plan.
    """

    q: Tensor
    goal: Tensor
    steps: Tensor
    reached: Tensor
    final_distance: Tensor
    start_distance: Tensor
    path_length: Tensor
    blocked_steps: Tensor
    optimal_steps: Tensor

    @property
    def trials(self) -> int:
        return self.q.shape[0]

    @property
    def horizon(self) -> int:
        return self.q.shape[1] - 1

    def summary(self) -> dict[str, float]:
        """The figures every control script reports."""
        reached = self.reached
        reachable = torch.isfinite(self.optimal_steps)
        planned = not bool(torch.isnan(self.optimal_steps).any())
        out = {
            "success_rate": float(reached.double().mean()),
            "mean_final_distance": float(self.final_distance.mean()),
            "median_final_distance": float(self.final_distance.median()),
            "mean_steps": float(self.steps.double().mean()),
            "mean_path_length": float(self.path_length.mean()),
            "blocked_step_fraction": float(
                self.blocked_steps.sum() / self.steps.sum().clamp_min(1)
            ),
            "trials": self.trials,
            "horizon": self.horizon,
        }
        nan = float("nan")
        if planned:
            hit = reached & reachable
            out["reachable_fraction"] = float(reachable.double().mean())
            out["reachable_success_rate"] = (
                float(hit.sum() / reachable.sum()) if bool(reachable.any()) else nan
            )
            ratio = self.steps[hit].double() / self.optimal_steps[hit].double().clamp_min(1)
            out["path_ratio"] = float(ratio.mean()) if bool(hit.any()) else nan
        else:
            out["reachable_fraction"] = out["reachable_success_rate"] = out["path_ratio"] = nan
        return out

    def save_trajectories(self, path: str | Path, sim: ArmSim) -> Path:
        """One ``torch.save`` of ``map_text``, ``lengths``, ``max_step``, ``q``, ``steps``
        and ``reached``, so that the figures can be replayed under the simulator's
        rules."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(
            {
                "map_text": sim.map.to_text(),
                "lengths": list(sim.params.lengths),
                "max_step": float(sim.max_step),
                "q": self.q.cpu(),
                "steps": self.steps.cpu(),
                "reached": self.reached.cpu(),
                "goal": self.goal.cpu(),
            },
            path,
        )
        return path


def evaluate(
    sim: ArmSim,
    controller: Controller,
    trials: int = 100,
    horizon: int = 50,
    generator: torch.Generator | None = None,
    plan: Plan | None = None,
    starts: Tensor | None = None,
    goals: Tensor | None = None,
    on_step=None,
    world: World | None = None,
) -> Evaluation:
    """Evaluate ``controller`` (plant state ``(B, n + 2)`` → action ``(B, n)``) on ``sim``'s
    map and goal; see the module docstring.  ``starts`` ``(trials, n)`` replaces the random
    starts; ``goals`` ``(trials, 2)`` gives every trial its own goal cell (local control:
    the plan's figures are then left out, as the plan is for the map's goal).  A controller
    output of the wrong shape or with a non-finite entry is a ``ValueError`` naming the
    trials.  ``on_step`` is passed on to the rollout (for example
    :meth:`torchfuzzy.control.Mocca.observe`, so that an adaptive model learns from the
    trials).

    ``world`` (several ranks under ``torchrun``) shares the trials: every rank draws the
    same starts, runs every ``world.size``-th trial, and every rank gets the whole
    evaluation back in trial order (the trials are the single-process ones; each rank's
    controller acts with its own random stream)."""
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be a positive int, got {trials!r}")
    episodes = ArmEpisodes(sim, horizon)
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    if starts is not None:
        starts = sim.check_state(starts)
        if starts.shape != (trials, sim.n_joints):
            raise ValueError(
                f"starts must have shape ({trials}, {sim.n_joints}), got {tuple(starts.shape)}"
            )
    state = episodes.reset(trials, generator, goal=goals, q=starts)
    if starts is not None:
        inside = sim.reached(state.q, state.goal)
        if bool(inside.any()):
            raise ValueError(f"starts {inside.nonzero().squeeze(-1).tolist()} are in the goal cell")
    if world is not None and world.distributed:
        mine = torch.arange(trials, device=sim.device)[world.rank :: world.size]
        part = evaluate(
            sim, controller, mine.numel(), horizon, generator, plan, state.q[mine],
            None if goals is None else goals[mine], on_step,
        ) if mine.numel() else None  # fmt: skip
        gathered = world.all_gather(None if part is None else (mine.cpu(), part.to("cpu")))
        index = torch.cat([g[0] for g in gathered if g is not None])
        whole = Evaluation.cat([g[1] for g in gathered if g is not None])
        return whole[torch.argsort(index)].to(sim.device)
    n = sim.n_joints
    blocked_steps = torch.zeros(trials, dtype=torch.long, device=sim.device)

    def watch(index, live, action, step):
        _check_action(action, index, n)
        blocked_steps.index_add_(0, index, step.info["blocked"].long())
        if on_step is not None:
            on_step(index, live, action, step)

    with torch.no_grad():  # judging, not training (an on_step hook may enable grad)
        done = rollout(controller, ArmPlant(sim), plant_state(state), horizon, on_step=watch)
    states = torch.cat([done.state[:1], done.next_state])[..., :n]  # (T + 1, N, n)
    moved = wrap_angle(states[1:] - states[:-1]).norm(dim=-1) * done.alive  # (T, N)
    q = states[-1]
    optimal = (
        optimal_steps(plan, states[0])
        if plan is not None and goals is None
        else torch.full((trials,), math.nan, dtype=torch.float64, device=sim.device)
    )
    return Evaluation(
        q=states.transpose(0, 1).contiguous(),
        goal=state.goal,
        steps=done.alive.sum(0),
        reached=done.terminated.any(0),
        final_distance=sim.distance(q, state.goal),
        start_distance=sim.distance(states[0], state.goal),
        path_length=moved.sum(0),
        blocked_steps=blocked_steps,
        optimal_steps=optimal.double(),
    )


def _check_action(action, index: Tensor, n: int) -> None:
    if not isinstance(action, Tensor) or not action.is_floating_point():
        raise ValueError(
            f"the controller must return a floating-point tensor, got {type(action).__name__}"
        )
    if action.shape != (index.numel(), n):
        raise ValueError(
            f"the controller must return shape ({index.numel()}, {n}) for the live trials, "
            f"got {tuple(action.shape)}"
        )
    bad = ~torch.isfinite(action).all(-1)
    if bool(bad.any()):
        trials = index[bad].tolist()
        shown = ", ".join(str(t) for t in trials[:10]) + (" …" if len(trials) > 10 else "")
        raise ValueError(f"the controller's output is not finite for trials {shown}")


# ---------------------------------------------------------------------- the reference
def _corners(plan: Plan, q: Tensor) -> Tensor:
    """The ``2^n`` grid indices of the grid cell around each ``q`` ``(N, n)`` → ``(N, 2^n, n)``."""
    n, m = q.shape[-1], plan.points_per_joint
    low = torch.floor(wrap_angle(q) / plan.resolution).long()  # (N, n)
    bits = torch.cartesian_prod(*[torch.tensor([0, 1], device=q.device)] * n).reshape(-1, n)
    return torch.remainder(low[:, None, :] + bits, m)


def _first_steps(plan: Plan, q: Tensor) -> tuple[Tensor, Tensor]:
    """For each start, the steps to the goal through each corner of its grid cell (``inf``
    where the corner is not free, not reachable, or the step to it is blocked) and the
    corners ``(N, 2^n, n)``."""
    sim = plan.sim
    corners = _corners(plan, q)
    target = plan.grid_state(corners)  # (N, C, n)
    dq = wrap_angle(target - q[:, None])
    ok = ~sim.blocked(q[:, None].expand_as(dq), dq)
    steps = plan.steps[tuple(corners.unbind(-1))]
    free = plan.free[tuple(corners.unbind(-1))]
    count = torch.where(ok & free & (steps >= 0), steps.double(), math.inf)
    return count, corners


def optimal_steps(plan: Plan, q: Tensor) -> Tensor:
    """The reference for continuous starts ``q`` ``(N, n)``: 0 in the goal cell, else one
    collision-free control step to a corner of the start's grid cell plus the optimal grid
    path from that corner, the best over the corners (``inf``: none reaches the goal)."""
    q = plan.sim.check_state(q)
    count, _ = _first_steps(plan, q)
    best = 1 + count.amin(1)
    goal = None if plan.goal is None else plan.goal
    return torch.where(plan.sim.reached(q, goal), 0.0, best)


def planner_controller(plan: Plan) -> Controller:
    """The optimal controller the reference describes: from an off-grid state one step to
    the best corner of its grid cell, then along an optimal grid path (the move to a
    neighbour with the fewest steps left, among the allowed ones)."""
    sim, moves = plan.sim, plan.moves
    m = plan.points_per_joint

    def control(state: Tensor) -> Tensor:
        q, _ = split_state(state, sim.n_joints)
        index = plan.grid_index(q)
        on_grid = (wrap_angle(plan.grid_state(index) - q).abs() < 1e-6).all(-1)
        # on the grid: the allowed move with the fewest steps left
        after = torch.remainder(index[:, None, :] + moves, m)  # (N, K, n)
        left = plan.steps[tuple(after.unbind(-1))].double()
        allowed = plan.allowed[(slice(None), *index.unbind(-1))].T  # (N, K)
        left = torch.where(allowed & (left >= 0), left, math.inf)
        grid_target = plan.grid_state(after[torch.arange(q.shape[0]), left.argmin(1)])
        # off the grid: the best corner
        count, corners = _first_steps(plan, q)
        corner_target = plan.grid_state(corners[torch.arange(q.shape[0]), count.argmin(1)])
        target = torch.where(on_grid[:, None], grid_target, corner_target)
        return wrap_angle(target - q)

    return control


# ---------------------------------------------------------------------- pictures
def distance_histogram(evaluation: Evaluation, bins: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Counts and bin edges of the final distances (Fig 8.26)."""
    d = evaluation.final_distance.double().cpu().numpy()
    top = max(float(d.max()), 1.0)
    return np.histogram(d, bins=bins, range=(0.0, top))


def histogram_image(evaluation: Evaluation, bins: int = 20, size=(480, 240)) -> np.ndarray:
    """The histogram of final distances as an RGB array (Fig 8.26), drawn with Pillow."""
    from PIL import Image, ImageDraw

    counts, edges = distance_histogram(evaluation, bins)
    w, h = size
    image = Image.new("RGB", size, (255, 255, 255))
    draw = ImageDraw.Draw(image)
    left, bottom, top = 40, h - 30, 20
    scale = (bottom - top) / max(int(counts.max()), 1)
    width = (w - left - 10) / bins
    for i, c in enumerate(counts):
        x0 = left + i * width
        draw.rectangle([x0 + 1, bottom - c * scale, x0 + width - 1, bottom], fill=(60, 110, 200))
    draw.line([left, bottom, w - 10, bottom], fill=(0, 0, 0))
    draw.line([left, top, left, bottom], fill=(0, 0, 0))
    draw.text((left, bottom + 5), "0", fill=(0, 0, 0))
    draw.text((w - 60, bottom + 5), f"{edges[-1]:.1f} cells", fill=(0, 0, 0))
    draw.text((5, top), str(int(counts.max())), fill=(0, 0, 0))
    summary = evaluation.summary()
    caption = (
        f"final distance: success {summary['success_rate']:.0%}, "
        f"mean {summary['mean_final_distance']:.2f}"
    )
    draw.text((left + 10, 2), caption, fill=(0, 0, 0))
    return np.asarray(image)


def trajectory_images(sim: ArmSim, evaluation: Evaluation, count: int = 4) -> list[np.ndarray]:
    """Pictures of the first ``count`` trials: the arm at its end, faint arms along the way and
    the tip's path (like Figs 8.27, 8.31)."""
    from arm_env.render import render

    images = []
    for i in range(min(count, evaluation.trials)):
        path = evaluation.q[i, : int(evaluation.steps[i]) + 1]
        images.append(render(sim, path[-1], trajectory=path, ghosts=3))
    return images


def log_evaluation(
    writer,
    tag: str,
    sim: ArmSim,
    evaluation: Evaluation,
    step: int = 0,
    folder: str | Path | None = None,
) -> None:
    """Scalars, the final-distance histogram (as a histogram and a picture) and a few
    trials to TensorBoard under ``tag/``; with ``folder``, the pictures also as PNG files
    (``final_distance_histogram.png``, ``trials.png``)."""
    from arm_env.render import log_image, save_png

    for key, value in evaluation.summary().items():
        if isinstance(value, float) and math.isfinite(value):
            writer.add_scalar(f"{tag}/{key}", value, step)
    writer.add_histogram(f"{tag}/final_distance", evaluation.final_distance.cpu(), step)
    histogram = histogram_image(evaluation)
    log_image(writer, f"{tag}/final_distance_histogram", histogram, step)
    trials = trajectory_images(sim, evaluation)
    for i, image in enumerate(trials):
        log_image(writer, f"{tag}/trial_{i}", image, step)
    if folder is not None:
        save_png(histogram, Path(folder) / "final_distance_histogram.png")
        if trials:
            save_png(np.concatenate(trials, 1), Path(folder) / "trials.png")


# ---------------------------------------------------------------------- replay
def replay_trajectories(path: str | Path, atol: float = 1e-3) -> dict[str, float]:
    """Check a trajectory file (:meth:`Evaluation.save_trajectories`) under the simulator's
    rules, from its own ``map_text``, ``lengths`` and ``max_step``: every step is within
    ``±max_step`` per joint and, executed from its start, ends within ``atol`` radians of
    the recorded next state; no recorded state collides; a trial's tip is in the goal
    cell at its last step and at no earlier one, exactly where ``reached`` says.  Returns
    the replayed figures; a violation is a ``ValueError`` naming the trial."""
    from arm_env.maps import from_text

    data = torch.load(path, weights_only=True)
    missing = {"map_text", "lengths", "max_step", "q", "steps", "reached"} - set(data)
    if missing:
        raise ValueError(f"{path} is not a trajectory file: it lacks {sorted(missing)}")
    sim = ArmSim(
        from_text(data["map_text"]), data["lengths"], data["max_step"], dtype=torch.float64
    )
    # a saved state is rounded to its dtype: a step between two of them is known to within
    # two roundings of an angle of at most π
    rounding = 2 * torch.finfo(data["q"].dtype).eps * math.pi
    q, steps, reached = data["q"].double(), data["steps"].long(), data["reached"].bool()
    goal = data.get("goal")
    trials, horizon = q.shape[0], q.shape[1] - 1
    collides = sim.collides(q.reshape(-1, sim.n_joints)).reshape(trials, horizon + 1)
    if bool(collides.any()):
        raise ValueError(f"trial {int(collides.any(1).nonzero()[0])} passes a colliding state")
    inside = sim.reached(
        q.reshape(-1, sim.n_joints),
        None if goal is None else goal.repeat_interleave(horizon + 1, 0),
    ).reshape(trials, horizon + 1)
    worst = 0.0
    for t in range(horizon):
        live = t < steps
        if not bool(live.any()):
            break
        dq = wrap_angle(q[:, t + 1] - q[:, t])
        large = live & (dq.abs() > sim.max_step * (1 + 1e-6) + rounding).any(-1)
        if bool(large.any()):
            raise ValueError(f"trial {int(large.nonzero()[0])} step {t} is larger than max_step")
        result = sim.step(q[live, t], dq[live], None if goal is None else goal[live])
        gap = wrap_angle(result.q - q[live, t + 1]).abs().amax(-1)
        if bool((gap > atol).any()):
            trial = int(live.nonzero()[int(gap.argmax())])
            raise ValueError(
                f"trial {trial} step {t} does not replay (off by {float(gap.max()):.3g} rad)"
            )
        worst = max(worst, float(gap.max()))
        early = inside[live, t] if t > 0 else torch.zeros_like(gap, dtype=torch.bool)
        if bool(early.any()):
            raise ValueError(f"a trial was in the goal before its last step (step {t})")
    last = inside[torch.arange(trials), steps]
    if not torch.equal(last, reached):
        wrong = (last != reached).nonzero().squeeze(-1).tolist()
        raise ValueError(f"reached disagrees with the replay for trials {wrong}")
    after = torch.arange(horizon + 1)[None] >= steps[:, None]
    if not bool(
        (q == q.gather(1, steps[:, None, None].expand(-1, 1, sim.n_joints))).all(-1)[after].all()
    ):
        raise ValueError("states after a trial's end do not repeat its last state")
    return {
        "trials": trials,
        "success_rate": float(last.double().mean()),
        "max_replay_error": worst,
    }
