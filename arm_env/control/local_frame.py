"""Local control inputs (thesis §8.1, Fig 8.3, Table 8.3).

- :func:`joint_frames`: for every joint, the arm seen from that joint with the target at
  unit distance on the +x axis (rotate about the joint, scale by the joint's distance to the
  target), in polar coordinates: the angle of the next joint, the angle and the radius of
  the tip — the inputs of Table 8.2's rule base, the same rules for every joint.
- :func:`local_inputs`: Table 8.3 — the first segment's angle, the second joint's and the
  tip's coordinates, and the target distance.  The coordinates are measured from the target
  (the thesis leaves the frame open; from the target, the inputs say where the arm is
  relative to what it must reach, which a target distance alone cannot).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from arm_env.world.sim import ArmSim, wrap_angle


def _polar(v: Tensor) -> tuple[Tensor, Tensor]:
    return torch.atan2(v[..., 1], v[..., 0]), v.norm(dim=-1)


def joint_frames(points: Tensor, target: Tensor) -> Tensor:
    """``points`` ``(B, n + 1, 2)`` (base, joints, tip), ``target`` ``(B, 2)`` →
    ``(B, n, 3)``: per joint ``j`` (at ``points[:, j]``), in its frame (origin at the joint,
    target at ``(1, 0)``): the angle of the next joint (``points[:, j + 1]``), the angle
    and the radius of the tip.  Angles in ``(-π, π]``."""
    joints = points[:, :-1]  # (B, n, 2)
    towards = target[:, None] - joints  # (B, n, 2)
    heading, scale = _polar(towards)  # (B, n)
    scale = scale.clamp_min(1e-9)
    nxt_angle, _ = _polar(points[:, 1:] - joints)
    tip_angle, tip_radius = _polar(points[:, -1:] - joints)
    return torch.stack(
        [wrap_angle(nxt_angle - heading), wrap_angle(tip_angle - heading), tip_radius / scale], -1
    )


def local_inputs(sim: ArmSim, q: Tensor, target: Tensor) -> Tensor:
    """Table 8.3 for ``q`` ``(B, n)`` and target points ``(B, 2)`` → ``(B, 6)``: ``q1``,
    the second joint's and the tip's ``(x, y)`` from the target, and the target's distance
    from the tip, each divided by its scale (``π``; the arm's reach) to lie in about
    ``[-1, 1]``."""
    points = sim.forward_kinematics(q)
    reach = float(sum(sim.params.lengths))
    joint2, tip = points[:, 1] - target, points[:, -1] - target
    distance = tip.norm(dim=-1, keepdim=True)
    return torch.cat([q[:, :1] / math.pi, joint2 / reach, tip / reach, distance / reach], -1)


def cell_center(sim: ArmSim, cell: Tensor) -> Tensor:
    """``(B, 2)`` ``(row, col)`` cells → their centres ``(B, 2)`` in world coordinates."""
    cell = cell.to(sim.dtype)
    return torch.stack([cell[:, 1] - sim.width / 2 + 0.5, sim.height / 2 - cell[:, 0] - 0.5], -1)


def point_cell(sim: ArmSim, point: Tensor) -> Tensor:
    """World points ``(B, 2)`` → the ``(row, col)`` cells that hold them (long)."""
    col = torch.floor(point[:, 0] + sim.width / 2).long().clamp(0, sim.width - 1)
    row = torch.floor(sim.height / 2 - point[:, 1]).long().clamp(0, sim.height - 1)
    return torch.stack([row, col], -1)


def fuzzy_joint_controller(sim: ArmSim, fis=None):
    """The fuzzy logic controller of §8.1.1: Table 8.2's rule base
    (:data:`torchfuzzy.fis.JOINT_CONTROL_RULES`, or ``fis``) applied to every joint through
    :func:`joint_frames`, its command in ``[-1, 1]`` times ``max_step``.  The next joint's
    angle enters as its size (the rules compare it with ``π/2``).  Returns a controller:
    plant state ``(B, n + 2)`` (joint angles, goal cell) → action ``(B, n)``."""
    from torchfuzzy.fis import FIS, JOINT_CONTROL_RULES

    fis = FIS.from_text(JOINT_CONTROL_RULES) if fis is None else fis
    n = sim.n_joints

    def act(state: Tensor) -> Tensor:
        q, goal = state[:, :n], state[:, n:].round().long()
        frames = joint_frames(sim.forward_kinematics(q), cell_center(sim, goal))  # (B, n, 3)
        frames = torch.cat([frames[..., :1].abs(), frames[..., 1:]], -1)
        with torch.no_grad():
            command = fis(frames.to(fis.dtype)).to(q.dtype)[..., 0]  # (B, n)
        return command.clamp(-1, 1) * sim.max_step

    return act
