"""Jang's (1993) function-approximation benchmarks as tensors.

- :func:`sinc_2d`: example 1, ``z = sinc(x) sinc(y)`` on an 11 × 11 grid over ``[-10, 10]²``.
- :func:`three_input`: example 2, ``(1 + x^0.5 + y^-1 + z^-1.5)^2``; 216 training points on
  ``{1…6}³`` and 125 checking points on ``{1.5…5.5}³``.
- :func:`mackey_glass_series` / :func:`mackey_glass_dataset`: example 4, the Mackey–Glass
  delay differential equation integrated by fourth-order Runge–Kutta, and the
  ``x(t-18), x(t-12), x(t-6), x(t) → x(t+6)`` pairs for ``t = 118 … 1117``.
- :func:`load_jang_file`: Jang's published ``.trn``/``.chk`` files (five columns).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchfuzzy._validation import check_positive, check_size


def sinc_2d(points: int = 11, low: float = -10.0, high: float = 10.0, dtype=torch.float64):
    """Example 1: ``(points², 2)`` grid inputs and ``(points², 1)`` targets."""
    axis = torch.linspace(low, high, check_size(points, "points"), dtype=dtype)
    x = torch.cartesian_prod(axis, axis)
    return x, torch.sinc(x / torch.pi).prod(1, keepdim=True)  # torch.sinc is sin(πx)/(πx)


def three_input(dtype=torch.float64) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Example 2: training ``(216, 3)``, ``(216, 1)`` and checking ``(125, 3)``, ``(125, 1)``."""

    def f(x: Tensor) -> Tensor:
        return (1 + x[:, :1] ** 0.5 + x[:, 1:2] ** -1 + x[:, 2:] ** -1.5) ** 2

    train_axis = torch.arange(1.0, 7.0, dtype=dtype)
    check_axis = torch.arange(1.5, 6.0, dtype=dtype)
    x_train = torch.cartesian_prod(train_axis, train_axis, train_axis)
    x_check = torch.cartesian_prod(check_axis, check_axis, check_axis)
    return x_train, f(x_train), x_check, f(x_check)


def mackey_glass_series(
    length: float = 1200.0,
    tau: float = 17.0,
    x0: float = 1.2,
    dt: float = 0.1,
    beta: float = 0.2,
    gamma: float = 0.1,
    n: float = 10.0,
) -> Tensor:
    r"""Integrate :math:`\dot x = \beta x(t-\tau) / (1 + x(t-\tau)^n) - \gamma x(t)` with
    ``x(t) = 0`` for ``t < 0`` and ``x(0) = x0`` by RK4 with step ``dt``; the delayed value at
    half steps is interpolated linearly.  Returns ``x`` at integer times ``0 … length``
    (float64)."""
    check_positive(length, "length")
    check_positive(tau, "tau")
    check_positive(dt, "dt")
    steps_per_unit = round(1.0 / dt)
    if abs(steps_per_unit * dt - 1.0) > 1e-9:
        raise ValueError(f"dt must divide 1 exactly, got {dt}")
    delay = round(tau / dt)
    if abs(delay * dt - tau) > 1e-9:
        raise ValueError(f"tau must be a multiple of dt, got tau={tau}, dt={dt}")
    total = round(length / dt)
    x = np.zeros(total + 1)
    x[0] = x0

    def past(i: float) -> float:  # x at step index i - delay, 0 before t = 0
        j = i - delay
        if j < 0:
            return 0.0
        lo = int(np.floor(j))
        frac = j - lo
        return x[lo] if frac == 0 else (1 - frac) * x[lo] + frac * x[lo + 1]

    def rate(value: float, delayed: float) -> float:
        return beta * delayed / (1.0 + delayed**n) - gamma * value

    for i in range(total):  # a scalar ODE: a plain loop is clearest and fast enough
        d0, dh, d1 = past(i), past(i + 0.5), past(i + 1)
        k1 = rate(x[i], d0)
        k2 = rate(x[i] + 0.5 * dt * k1, dh)
        k3 = rate(x[i] + 0.5 * dt * k2, dh)
        k4 = rate(x[i] + dt * k3, d1)
        x[i + 1] = x[i] + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return torch.from_numpy(x[::steps_per_unit].copy())


def mackey_glass_dataset(
    series: Tensor | None = None, start: int = 118, count: int = 1000
) -> tuple[Tensor, Tensor]:
    """Pairs ``[x(t-18), x(t-12), x(t-6), x(t)] → x(t+6)`` for ``t = start … start+count-1``
    (Jang: 118 … 1117; the first 500 train, the rest check)."""
    series = mackey_glass_series() if series is None else series
    t = torch.arange(start, start + count)
    if int(t[0]) < 18 or int(t[-1]) + 6 >= series.shape[0]:
        raise ValueError(f"series of length {series.shape[0]} is too short for t={start}…")
    x = torch.stack([series[t - 18], series[t - 12], series[t - 6], series[t]], 1)
    return x, series[t + 6][:, None]


#: Jang's Mackey–Glass files and his final published model, shipped with the package
JANG_DATA = Path(__file__).resolve().parent / "data" / "jang"
JANG_FILES = ("mackey_glass.trn", "mackey_glass.chk", "published_model.json")


def _jang_path(path: str | Path) -> Path:
    """A file's path, or one of :data:`JANG_FILES` by name (shipped with the package, so it is
    found from an installed wheel as from a clone)."""
    path = Path(path)
    if not path.exists() and str(path) in JANG_FILES:
        return JANG_DATA / str(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file (bundled names: {', '.join(JANG_FILES)})")
    return path


def load_jang_file(path: str | Path, dtype=torch.float64) -> tuple[Tensor, Tensor]:
    """A whitespace-separated file of rows ``x1 … xD y`` → ``(N, D)``, ``(N, 1)``; ``path``
    may name a bundled file: ``load_jang_file("mackey_glass.trn")``."""
    path = _jang_path(path)
    try:
        data = np.loadtxt(path, ndmin=2)
    except ValueError as err:
        raise ValueError(f"{path}: not a numeric table ({err})") from None
    if data.shape[1] < 2:
        raise ValueError(f"{path}: needs at least 2 columns, got {data.shape[1]}")
    if not np.isfinite(data).all():
        raise ValueError(f"{path}: contains NaN or Inf")
    tensor = torch.as_tensor(data, dtype=dtype)
    return tensor[:, :-1], tensor[:, -1:]


def ape(prediction: Tensor, target: Tensor) -> float:
    """Average percentage error ``100 / P · Σ |T - O| / |T|`` (Jang's example 2)."""
    return float(((prediction - target).abs() / target.abs()).mean() * 100)


def ndei(prediction: Tensor, target: Tensor) -> float:
    """Non-dimensional error index: RMSE divided by the target's standard deviation."""
    rmse = (prediction - target).double().square().mean().sqrt()
    return float(rmse / target.double().std(unbiased=False))


def published_model_rules_text(path: str | Path = "published_model.json") -> str:
    """Rule text for the final Mackey–Glass ANFIS printed in Jang (1993) (Table VI premises and
    the consequent matrix C), from the JSON that records it; ``from_rules_text`` loads it.

    The JSON gives bell parameters ``(a, b, c)`` for the terms SMALL and LARGE of every input
    and a 16 × 5 matrix ``C``; rule ``k`` uses term bit ``(k >> (D-1-d)) & 1`` on input ``d``
    (the first input varies slowest) and outputs ``C[k] · [x, 1]``.
    """
    import json

    path = _jang_path(path)
    spec = json.loads(path.read_text())
    try:
        inputs, output, premises, matrix = (
            spec["inputs"],
            spec["output"],
            spec["premises"],
            spec["C"],
        )
    except KeyError as err:
        raise ValueError(f"{path}: missing key {err}") from None
    d = len(inputs)
    if len(matrix) != 2**d or any(len(row) != d + 1 for row in matrix):
        raise ValueError(f"{path}: C must be {2**d} rows of {d + 1} numbers")
    header = (
        f"# torchfuzzy ANFIS inputs={','.join(inputs)} outputs={output} "
        "membership=bell t_norm=product order=1"
    )
    lines = [header]
    for k, row in enumerate(matrix):
        terms = []
        for i, name in enumerate(inputs):
            label = ("SMALL", "LARGE")[(k >> (d - 1 - i)) & 1]
            p = premises[name][label]
            terms.append(f"{name} is {label} bell(a={p['a']}, b={p['b']}, c={p['c']})")
        linear = " + ".join(f"{c}*{name}" for c, name in zip(row[:d], inputs))
        lines.append(f"R{k + 1}: IF {' AND '.join(terms)} THEN {output} = {linear} + {row[d]}")
    return "\n".join(lines) + "\n"
