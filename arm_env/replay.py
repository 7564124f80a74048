"""Replay: a saved trajectory file checked under the simulator's rules, from the map and
arm it describes (:func:`replay_trajectories`)."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from arm_env.sim import ArmSim, wrap_angle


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
