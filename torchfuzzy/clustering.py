"""Clustering used to place rules and hidden units (thesis §2.4.2).

- :func:`kmeans`: Lloyd's k-means through scikit-learn (k-means++ seeding).
- :func:`fuzzy_c_means` / :class:`FuzzyCMeans`: Bezdek's fuzzy c-means, in torch (any device).
- :func:`subtractive_clustering`: Chiu's subtractive (mountain) clustering, in torch.

Each takes ``(N, D)`` data and returns centres ``(K, D)`` on the data's device and dtype.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torchfuzzy._distances import squared_distances_to
from torchfuzzy._validation import (
    NotFittedError,
    check_finite,
    check_positive,
    check_size,
    check_tensor,
    choose,
)


def _check_data(x: Tensor, name: str = "x") -> Tensor:
    x = check_tensor(x, name)
    if x.dim() != 2 or not x.is_floating_point():
        raise ValueError(
            f"{name} must be a floating-point (N, D) matrix, got shape {tuple(x.shape)} "
            f"and dtype {x.dtype}"
        )
    if x.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one sample, got 0")
    return check_finite(x, name)


def _check_count(count: int, name: str, x: Tensor) -> int:
    """A cluster count: a positive int, at most the samples of ``x``."""
    check_size(count, name)
    if count > x.shape[0]:
        raise ValueError(f"{name} ({count}) must not exceed the {x.shape[0]} samples")
    return count


def _seed(generator: torch.Generator | None) -> int:
    if generator is None:
        return int(torch.randint(0, 2**31 - 1, ()).item())
    return int(torch.randint(0, 2**31 - 1, (), generator=generator).item())


def kmeans(
    x: Tensor, n_clusters: int, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor]:
    """k-means centres ``(K, D)`` and the label ``(N,)`` of each sample (scikit-learn)."""
    from sklearn.cluster import KMeans

    x = _check_data(x)
    _check_count(n_clusters, "n_clusters", x)
    data = x.detach().cpu().double().numpy()
    km = KMeans(n_clusters=n_clusters, n_init=4, random_state=_seed(generator)).fit(data)
    centers = torch.as_tensor(km.cluster_centers_, dtype=x.dtype, device=x.device)
    labels = torch.as_tensor(km.labels_.astype(np.int64), device=x.device)
    return centers, labels


class FuzzyCMeans:
    """Bezdek's fuzzy c-means as an estimator (scikit-learn's conventions: ``fit`` returns
    the estimator, learnt attributes end in ``_``).

    Alternates ``c_k = Σ u_nk^m x_n / Σ u_nk^m`` and ``u_nk ∝ d_nk^(-2/(m-1))`` until the
    memberships move less than ``tol`` (or ``max_iter`` iterations).  Distances come from
    :func:`torchfuzzy._distances.squared_distances_to`, which shifts both sides by the centres'
    mean first, so float32 data far from the origin cluster as well as data near it.

    Args:
        n_clusters: clusters ``K``.
        m: the fuzzifier, ``> 1`` (2 is Bezdek's usual choice).
        max_iter, tol: stopping rule.
        init: ``"random"`` (random memberships, rows summing to 1: scikit-fuzzy's start) or
            a ``(K, D)`` tensor of initial centres.
        generator: seeds the random start.

    Attributes (after :meth:`fit`):
        cluster_centers_: ``(K, D)``.
        memberships_: ``(N, K)``, rows summing to 1.
        objective_history_: the objective ``J = Σ_nk u_nk^m |x_n - c_k|²`` after each
            iteration (non-increasing).
        n_iter_: iterations used.
        partition_coefficient_: ``Σ u_nk² / N`` in ``[1/K, 1]`` (scikit-fuzzy's ``fpc``; 1 is
            a crisp partition).
    """

    def __init__(
        self,
        n_clusters: int,
        m: float = 2.0,
        max_iter: int = 300,
        tol: float = 1e-6,
        init: str | Tensor = "random",
        generator: torch.Generator | None = None,
    ) -> None:
        self.n_clusters = check_size(n_clusters, "n_clusters")
        self.m = check_positive(m, "m")
        if self.m <= 1.0:
            raise ValueError(f"m (fuzzifier) must be > 1, got {m}")
        self.max_iter = check_size(max_iter, "max_iter")
        self.tol = check_positive(tol, "tol", allow_zero=True)
        if isinstance(init, str):
            choose(init, {"random": None}, "init")
        else:
            init = check_finite(check_tensor(init, "init"), "init")
            if init.dim() != 2 or init.shape[0] != n_clusters:
                raise ValueError(
                    f"init must be 'random' or a ({n_clusters}, D) tensor of centres, got "
                    f"shape {tuple(init.shape)}"
                )
        self.init = init
        self.generator = generator

    def _memberships(self, x: Tensor, centers: Tensor) -> tuple[Tensor, Tensor]:
        d2 = squared_distances_to(x, centers).clamp_min(torch.finfo(x.dtype).tiny)  # (N, K)
        # u_nk = 1 / Σ_j (d_nk / d_nj)^(2/(m-1)), in log space to survive tiny distances
        return torch.softmax(-d2.log() / (self.m - 1.0), dim=1), d2

    def fit(self, x: Tensor) -> FuzzyCMeans:
        x = _check_data(x)
        _check_count(self.n_clusters, "n_clusters", x)
        if isinstance(self.init, str):
            u = torch.rand(x.shape[0], self.n_clusters, generator=self.generator, dtype=x.dtype).to(
                x.device
            )
            u = u / u.sum(1, keepdim=True)
        else:
            if self.init.shape[1] != x.shape[1]:
                raise ValueError(
                    f"init centres have {self.init.shape[1]} features, x has {x.shape[1]}"
                )
            u, _ = self._memberships(x, self.init.to(x))
        # centred data: the weighted means that make the centres then keep the dtype's
        # precision however far the data lie from the origin (float32 at an offset of 1000
        # would otherwise lose about 1e-4 of every centre)
        offset = x.mean(0)
        x = x - offset
        history = []
        for _ in range(self.max_iter):
            um = u**self.m  # (N, K)
            centers = (um.T @ x) / um.sum(0)[:, None]  # (K, D)
            new_u, d2 = self._memberships(x, centers)
            history.append((new_u**self.m * d2).sum())
            shift = float((new_u - u).abs().max())
            u = new_u
            if shift < self.tol:
                break
        self.cluster_centers_, self.memberships_ = centers + offset, u
        self.objective_history_ = torch.stack(history).tolist()  # one transfer, not one a step
        self.n_iter_ = len(history)
        self.partition_coefficient_ = float(u.square().sum() / x.shape[0])
        return self

    def predict(self, x: Tensor) -> Tensor:
        """Memberships ``(N, K)`` of new samples in the fitted clusters."""
        if not hasattr(self, "cluster_centers_"):
            raise NotFittedError("FuzzyCMeans is not fitted: call fit(x) first")
        x = _check_data(x)
        if x.shape[1] != self.cluster_centers_.shape[1]:
            raise ValueError(
                f"x has {x.shape[1]} features, the clusters {self.cluster_centers_.shape[1]}"
            )
        return self._memberships(x.to(self.cluster_centers_), self.cluster_centers_)[0]


def fuzzy_c_means(
    x: Tensor,
    n_clusters: int,
    m: float = 2.0,
    max_iter: int = 300,
    tol: float = 1e-6,
    generator: torch.Generator | None = None,
    init: str | Tensor = "random",
) -> tuple[Tensor, Tensor]:
    """Fuzzy c-means (Bezdek): centres ``(K, D)`` and memberships ``(N, K)`` (rows sum to 1).
    :class:`FuzzyCMeans` is the same with the objective history, the iterations used, the
    partition coefficient and prediction on new data."""
    model = FuzzyCMeans(n_clusters, m, max_iter, tol, init, generator).fit(x)
    return model.cluster_centers_, model.memberships_


def subtractive_clustering(
    x: Tensor,
    radius: float = 0.5,
    n_centers: int | None = None,
    squash: float = 1.25,
    accept: float = 0.5,
    reject: float = 0.15,
    chunk_size: int = 4096,
) -> Tensor:
    """Chiu's subtractive clustering: centres ``(K, D)`` picked from the samples.

    Data are scaled to the unit hypercube; each sample's potential is
    ``P_i = Σ_j exp(-4 |x_i - x_j|^2 / radius^2)``.  The highest potential becomes a centre and
    its neighbourhood's potential is subtracted (radius ``squash · radius``).  With ``n_centers``
    given, exactly that many centres are taken in this order; otherwise Chiu's accept/reject
    ratios decide when to stop.
    """
    x = _check_data(x)
    radius = check_positive(radius, "radius")
    if n_centers is not None:
        _check_count(n_centers, "n_centers", x)
    low, high = x.amin(0), x.amax(0)
    scaled = (x - low) / torch.where(high > low, high - low, torch.ones_like(high))
    alpha = 4.0 / radius**2
    beta = 4.0 / (squash * radius) ** 2
    potential = torch.cat(
        [
            torch.exp(-alpha * torch.cdist(scaled[i : i + chunk_size], scaled).square()).sum(1)
            for i in range(0, x.shape[0], chunk_size)
        ]
    )
    chosen: list[int] = []
    first = None
    while len(chosen) < (n_centers or x.shape[0]):
        best = int(potential.argmax())
        p = float(potential[best])
        if first is None:
            first = p
        elif n_centers is None:
            if p < reject * first:
                break
            if p < accept * first:
                d_min = float(torch.cdist(scaled[best : best + 1], scaled[chosen]).min())
                if d_min / radius + p / first < 1.0:
                    potential[best] = 0.0  # grey zone and too close: discard this candidate
                    continue
        chosen.append(best)
        d2 = (scaled - scaled[best]).square().sum(1)
        potential = potential - p * torch.exp(-beta * d2)
        potential[best] = -torch.inf  # never picked twice, even when n_centers forces more
    return x[chosen].clone()


PLACEMENTS = ("kmeans", "fcm", "subtractive", "samples")


def place_rules(
    x: Tensor, n_rules: int, method: str = "kmeans", generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor]:
    """Rule centres on data and each rule's per-input spread, for initialising rule bases.

    ``method``: ``"kmeans"``, ``"fcm"`` (fuzzy c-means), ``"subtractive"`` or ``"samples"``
    (random distinct samples).  A rule's spread is the standard deviation of the samples
    nearest to it, at least a tenth of the input's overall spread (so no rule starts as a
    spike).  Returns centres and spreads, both ``(n_rules, D)``.
    """
    choose(method, dict.fromkeys(PLACEMENTS), "initialisation method")
    x = _check_data(x)
    if x.shape[0] < n_rules:
        raise ValueError(f"initialize needs at least n_rules={n_rules} samples, got {x.shape[0]}")
    if method == "kmeans":
        centers, _ = kmeans(x, n_rules, generator)
    elif method == "fcm":
        centers, _ = fuzzy_c_means(x, n_rules, generator=generator)
    elif method == "subtractive":
        centers = subtractive_clustering(x, n_centers=n_rules)
        if centers.shape[0] < n_rules:
            raise ValueError(
                f"subtractive clustering found {centers.shape[0]} centres, fewer than "
                f"n_rules={n_rules}"
            )
    else:
        pick = torch.randperm(x.shape[0], generator=generator)[:n_rules]
        centers = x[pick.to(x.device)]
    nearest = torch.cdist(x, centers).argmin(1)  # (N,)
    spread = x.std(0, unbiased=False).clamp_min(torch.finfo(x.dtype).eps)  # (D,)
    spreads = spread.expand(n_rules, -1).clone()
    for r in range(n_rules):  # R iterations at initialisation only
        members = x[nearest == r]
        if members.shape[0] > 1:
            spreads[r] = members.std(0, unbiased=False)
    return centers, torch.maximum(spreads, 0.1 * spread)
