"""Charts of the harness and the scripts, drawn with matplotlib (the ``[train]`` extra) and
returned as RGB arrays for TensorBoard and PNG files: axes with ticks and labels, a colour
bar on value maps.

matplotlib is used through its object API on the Agg canvas (no ``pyplot``, no global
figure state), so charts can be drawn from any thread and on machines without a display.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _figure(size: tuple[float, float]):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "the charts need matplotlib: pip install 'torchfuzzy-control[train]'"
        ) from err
    figure = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def figure_array(figure) -> np.ndarray:
    """A drawn figure as an ``(H, W, 3)`` uint8 array."""
    figure.canvas.draw()
    return np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()


def histogram_chart(
    counts: np.ndarray,
    edges: np.ndarray,
    title: str = "",
    xlabel: str = "",
    ylabel: str = "count",
    size: tuple[float, float] = (6.4, 3.6),
) -> np.ndarray:
    """Bars of ``counts`` over the bins ``edges`` (``len(counts) + 1``)."""
    counts, edges = np.asarray(counts), np.asarray(edges)
    if edges.shape != (counts.shape[0] + 1,):
        raise ValueError(f"edges must have {counts.shape[0] + 1} entries, got {edges.shape}")
    figure = _figure(size)
    axes = figure.add_subplot()
    axes.bar(edges[:-1], counts, width=np.diff(edges), align="edge", edgecolor="white")
    axes.set(title=title, xlabel=xlabel, ylabel=ylabel, xlim=(edges[0], edges[-1]))
    axes.grid(axis="y", alpha=0.3)
    return figure_array(figure)


def value_maps_chart(
    maps: dict[str, np.ndarray],
    extent: tuple[float, float, float, float],
    vmax: float,
    xlabel: str,
    ylabel: str,
    title: str = "",
    colorbar: str = "value",
    size: tuple[float, float] = (10.0, 4.4),
) -> np.ndarray:
    """Maps ``(rows, cols)`` side by side on one colour scale ``[0, vmax]`` with one colour
    bar; NaN cells (states that collide) black.  ``extent``: ``(left, right, bottom, top)``
    of the axes, ``maps``' first row at the bottom."""
    from matplotlib import colormaps

    figure = _figure(size)
    grid = figure.subplots(1, len(maps), squeeze=False)[0]
    cmap = colormaps["viridis"].with_extremes(bad="black")
    image = None
    for axes, (name, values) in zip(grid, maps.items()):
        image = axes.imshow(np.ma.masked_invalid(values), origin="lower", extent=extent,
                            cmap=cmap, vmin=0.0, vmax=vmax, aspect="auto",
                            interpolation="nearest")  # fmt: skip
        axes.set(title=name, xlabel=xlabel, ylabel=ylabel)
    figure.colorbar(image, ax=list(grid), label=colorbar)
    if title:
        figure.suptitle(title)
    return figure_array(figure)


def line_chart(
    x: Sequence[float],
    series: dict[str, Sequence[float]],
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    size: tuple[float, float] = (6.4, 3.6),
) -> np.ndarray:
    """Lines with markers (e.g. train and test error against σ, Fig 8.25), one per series,
    with a legend."""
    if not series or any(len(v) != len(x) for v in series.values()) or len(x) < 1:
        raise ValueError("line_chart needs series of the same length as x (at least one point)")
    figure = _figure(size)
    axes = figure.add_subplot()
    for name, values in series.items():
        axes.plot(x, values, marker="o", label=name)
    axes.set(title=title, xlabel=xlabel, ylabel=ylabel)
    axes.grid(alpha=0.3)
    axes.legend()
    return figure_array(figure)
