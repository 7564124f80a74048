"""Motions of any size for exploration (thesis chapter 7): an action of the GA is a joint-space
motion that may span many control steps; it is executed as its control steps, each exactly
as :meth:`ArmSim.step <arm_env.world.sim.ArmSim.step>` executes one.  What an exploration
solution does is therefore, bit for bit, what its fractured control steps do
(:func:`arm_env.exploration.explore.fracture`).

:class:`~arm_env.world.sim.ArmSim` stays the plant (one control step at a time); this module is
the motion search that exploration runs on it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from arm_env.world.ccd import wrap_angle
from arm_env.world.sim import ArmSim

#: the longest motion :func:`move` and :func:`execute` accept, in control steps
MAX_CONTROL_STEPS = 1 << 20


def execute(sim: ArmSim, q0: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
    """Run ``actions`` ``(..., A, n)`` from ``q0`` ``(..., n)`` one after another, each as
    its :meth:`~arm_env.world.sim.ArmSim.control_steps` (a step that stops at a contact ends
    there and the next starts from where it stopped).

    All actions of all arms advance together under the simulator's continuous collision;
    an arm goes on to its next action as soon as it has ended one.

    Returns:
        the state after each action ``(..., A, n)`` (wrapped) and whether any of its
        steps was ``blocked`` ``(..., A)``.
    """
    if not isinstance(actions, Tensor) or actions.dim() < 2:
        raise ValueError(
            "actions must be a tensor of shape (..., A, n), got "
            f"{tuple(actions.shape) if isinstance(actions, Tensor) else type(actions).__name__}"
        )
    q0 = sim.check_state(q0, "q0")
    actions = sim.check_state(actions, "actions")
    batch = _broadcast(q0.shape[:-1], actions.shape[:-2])
    q0 = q0.expand(*batch, sim.n_joints)
    actions = actions.expand(*batch, *actions.shape[-2:])
    count, piece = sim.control_steps(actions)
    if actions.numel() and float(count.max()) > MAX_CONTROL_STEPS:
        raise ValueError(
            f"an action is too large: a motion of {float(count.max()):.3g} control steps "
            f"(at most {MAX_CONTROL_STEPS})"
        )
    ends, blocked = sim.ccd.advance(q0, piece, count)
    return wrap_angle(ends), blocked


def move(sim: ArmSim, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor]:
    """One motion by ``dq`` ``(..., n)`` of any size from ``q`` (see :func:`execute`):
    the new ``q`` (wrapped) and whether any of its control steps was ``blocked``."""
    dq = sim.check_state(dq, "dq")
    states, blocked = execute(sim, q, dq[..., None, :])
    return states[..., 0, :], blocked[..., 0]


def _broadcast(a, b):
    try:
        return torch.broadcast_shapes(a, b)
    except RuntimeError:
        raise ValueError(
            f"the batch shapes of the start {tuple(a)} and of the actions {tuple(b)} do not "
            "broadcast"
        ) from None
