"""What the harness shows of an evaluation: the final-distance histogram (Fig 8.26), a
strip of trials (Figs 8.27, 8.31), and both with the figures in TensorBoard and as PNG
files."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from arm_env.world.sim import ArmSim

if TYPE_CHECKING:  # arm_env.harness.evaluate imports this module
    from arm_env.harness.evaluate import Evaluation


def distance_histogram(evaluation: Evaluation, bins: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Counts and bin edges of the final distances (Fig 8.26)."""
    d = evaluation.final_distance.double().cpu().numpy()
    top = max(float(d.max()), 1.0)
    return np.histogram(d, bins=bins, range=(0.0, top))


def histogram_image(evaluation: Evaluation, bins: int = 20) -> np.ndarray:
    """The histogram of final distances as an RGB array (Fig 8.26): trials against the tip's
    final distance to the goal in cells, success and mean distance in the title."""
    from arm_env.pictures.charts import histogram_chart

    counts, edges = distance_histogram(evaluation, bins)
    summary = evaluation.summary()
    title = (
        f"{evaluation.trials} trials: success {summary['success_rate']:.1%}, "
        f"mean final distance {summary['mean_final_distance']:.2f} cells"
    )
    return histogram_chart(counts, edges, title, "final distance to the goal (cells)", "trials")


def trajectory_images(sim: ArmSim, evaluation: Evaluation, count: int = 4) -> list[np.ndarray]:
    """Pictures of the first ``count`` trials: the arm at its end, faint arms along the way and
    the tip's path (like Figs 8.27, 8.31)."""
    from arm_env.pictures.render import render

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
    from arm_env.pictures.render import log_image, save_png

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
