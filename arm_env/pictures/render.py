"""Pictures of the arm world (thesis chapter 4): map, goal, arms and trajectories as RGB arrays, PNG
files and TensorBoard images (drawn with Pillow)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

try:
    from PIL import Image, ImageDraw
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "arm_env.pictures.render (pictures of the arm) needs Pillow: "
        "pip install 'torchfuzzy-control[train]'"
    ) from err
from torch import Tensor

from arm_env.world.maps import GridMap
from arm_env.world.sim import ArmSim
from torchfuzzy.distributed import atomic_write

COLORS = {
    "free": (250, 250, 250),
    "obstacle": (40, 40, 48),
    "goal": (120, 200, 120),
    "grid": (225, 225, 225),
    "arm": (30, 90, 200),
    "joint": (20, 40, 110),
    "base": (0, 0, 0),
    "ghost": (170, 195, 235),
    "trajectory": (235, 120, 30),
}


def render(
    world: ArmSim | GridMap,
    q: Tensor | None = None,
    trajectory: Tensor | None = None,
    goal: tuple[int, int] | None = None,
    cell_pixels: int = 24,
    ghosts: int = 6,
) -> np.ndarray:
    """An ``(H·cell_pixels, W·cell_pixels, 3)`` uint8 image.

    Args:
        world: the simulator (or just a map, for a picture without arms).
        q: arm state(s) ``(n,)`` or ``(A, n)`` to draw.
        trajectory: states ``(T, n)`` along a path: the tip's track is drawn, with up to
            ``ghosts`` faint arms along it.
        goal: goal cell to highlight (default the map's).
    """
    grid = world.map if isinstance(world, ArmSim) else world
    h, w, px = grid.height, grid.width, int(cell_pixels)
    image = Image.new("RGB", (w * px, h * px), COLORS["free"])
    draw = ImageDraw.Draw(image)
    occupancy = grid.occupancy.tolist()
    goal = goal if goal is not None else grid.goal
    for r in range(h):  # one rectangle per cell
        for c in range(w):
            if occupancy[r][c]:
                fill = COLORS["obstacle"]
            elif goal is not None and (r, c) == tuple(goal):
                fill = COLORS["goal"]
            else:
                continue
            draw.rectangle([c * px, r * px, (c + 1) * px - 1, (r + 1) * px - 1], fill=fill)
    for i in range(1, w):
        draw.line([(i * px, 0), (i * px, h * px)], fill=COLORS["grid"])
    for i in range(1, h):
        draw.line([(0, i * px), (w * px, i * px)], fill=COLORS["grid"])

    def pixel(point) -> tuple[float, float]:
        return ((point[0] + w / 2) * px, (h / 2 - point[1]) * px)

    if (q is not None or trajectory is not None) and not isinstance(world, ArmSim):
        raise ValueError("drawing arms needs the ArmSim (for its segment lengths), not a map")
    if trajectory is not None:
        points = world.forward_kinematics(trajectory.to(world.device, world.dtype)).cpu()
        picks = np.linspace(0, len(points) - 1, min(ghosts, len(points))).round().astype(int)
        for i in picks:
            draw.line([pixel(p) for p in points[i].tolist()], fill=COLORS["ghost"], width=2)
        track = [pixel(p) for p in points[:, -1].tolist()]
        if len(track) > 1:
            draw.line(track, fill=COLORS["trajectory"], width=3)
    if q is not None:
        arms = (
            world.forward_kinematics(q.to(world.device, world.dtype))
            .cpu()
            .reshape(-1, world.n_joints + 1, 2)
        )
        radius = max(2, px // 6)
        for arm in arms.tolist():
            draw.line([pixel(p) for p in arm], fill=COLORS["arm"], width=max(2, px // 6))
            for p in arm[1:]:
                x, y = pixel(p)
                draw.ellipse([x - radius, y - radius, x + radius, y + radius], fill=COLORS["joint"])
    x, y = pixel((0.0, 0.0))
    r = max(3, px // 4)
    draw.rectangle([x - r, y - r, x + r, y + r], fill=COLORS["base"])
    return np.asarray(image)


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """``image`` as a PNG file at ``path``, written atomically (the old file or the whole
    new one, never a part)."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return atomic_write(path, buffer.getvalue())


def log_image(writer, tag: str, image: np.ndarray, step: int = 0) -> None:
    """Add an image from :func:`render` to a TensorBoard ``SummaryWriter``."""
    writer.add_image(tag, torch.from_numpy(image.copy()), step, dataformats="HWC")
