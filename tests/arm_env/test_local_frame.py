import math

import pytest
import torch

from arm_env import ArmSim
from arm_env.control.local_frame import (
    cell_center,
    fuzzy_joint_controller,
    joint_frames,
    local_inputs,
    point_cell,
)
from torchfuzzy.fis import FIS, JOINT_CONTROL_RULES


def test_joint_frames_by_hand():
    # base (0,0), joint (1,0), tip (1,1); target (2,0)
    points = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]], dtype=torch.float64)
    frames = joint_frames(points, torch.tensor([[2.0, 0.0]], dtype=torch.float64))
    # joint 0: target at distance 2 along +x; next joint at angle 0, tip at π/4, radius √2/2
    # joint 1 at (1,0): target at distance 1 along +x; the tip (its next joint) at π/2, radius 1
    expected = [[0.0, math.pi / 4, math.sqrt(2) / 2], [math.pi / 2, math.pi / 2, 1.0]]
    torch.testing.assert_close(frames[0], torch.tensor(expected, dtype=torch.float64))
    # rotating the whole picture about joint 0 changes nothing in its frame
    turn = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=torch.float64)  # +90°
    frames_turned = joint_frames(points @ turn.T, torch.tensor([[0.0, 2.0]], dtype=torch.float64))
    torch.testing.assert_close(frames_turned[0, 0], frames[0, 0])


def test_local_inputs_by_hand():
    sim = ArmSim("open", dtype=torch.float64)
    q = torch.tensor([[0.0, math.pi / 2, 0.0]], dtype=torch.float64)  # (3,0) then up to (3,6)
    target = torch.tensor([[3.0, 2.0]], dtype=torch.float64)
    x = local_inputs(sim, q, target)
    expected = [0.0, 0.0, -2.0 / 9, 0.0, 4.0 / 9, 4.0 / 9]  # q1/π, joint 2 and tip from target
    torch.testing.assert_close(x[0], torch.tensor(expected, dtype=torch.float64))


def test_cells_and_centres_round_trip():
    sim = ArmSim("open")
    cells = torch.tensor([[0, 0], [10, 3], [19, 19]])
    assert torch.equal(point_cell(sim, cell_center(sim, cells)), cells)


@pytest.mark.parametrize(
    "next_angle, tip_angle, radius, output",
    [  # Table 8.2, row by row
        (0.5, -0.5, 0.4, -1), (0.5, -0.5, 1.2, 1), (0.5, 0.5, 0.4, -1), (0.5, 0.5, 1.2, 1),
        (2.5, -0.5, 0.4, -1), (2.5, -0.5, 1.2, -1), (2.5, 0.5, 0.4, -1), (2.5, 0.5, 1.2, 1),
    ],
)  # fmt: skip
def test_the_fuzzy_controller_follows_table_8_2_through_the_transform(
    next_angle, tip_angle, radius, output
):
    fis = FIS.from_text(JOINT_CONTROL_RULES)
    assert float(fis(torch.tensor([[next_angle, tip_angle, radius]])).sign()) == output
    # a two-segment arm whose base frame shows that row for the target cell's centre:
    # segment 1 along next_angle, the tip at (tip_angle, radius) about the target direction
    target = torch.tensor([3.5, 0.5], dtype=torch.float64)  # the centre of cell (9, 13)
    heading, scale = math.atan2(target[1], target[0]), float(target.norm())
    tip = (
        scale
        * radius
        * torch.tensor([math.cos(heading + tip_angle), math.sin(heading + tip_angle)])
    )
    joint = torch.tensor([math.cos(heading + next_angle), math.sin(heading + next_angle)])
    second = tip.double() - joint.double()  # the second segment joins the joint to the tip
    sim = ArmSim("open", lengths=(1.0, float(second.norm())), dtype=torch.float64)
    first = heading + next_angle
    q = torch.tensor([[first, math.atan2(second[1], second[0]) - first]], dtype=torch.float64)
    goal = point_cell(sim, target[None])
    frames = joint_frames(sim.forward_kinematics(q), cell_center(sim, goal))
    expected_frame = torch.tensor([next_angle, tip_angle, radius], dtype=torch.float64)
    torch.testing.assert_close(frames[0, 0], expected_frame)
    act = fuzzy_joint_controller(sim, fis)(torch.cat([q, goal.double()], -1))
    expect = fis(torch.cat([frames[..., :1].abs(), frames[..., 1:]], -1).float())[..., 0]
    torch.testing.assert_close(act[0], expect[0].double() * sim.max_step, atol=1e-6, rtol=0)
    assert float(act[0, 0].sign()) == output
