"""Nearest-neighbourhood clustering function (thesis eq 2.11, §2.4.2.5, §8.2.3, §8.3.3–8.3.5)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from torchfuzzy._validation import (
    NotFittedError,
    check_finite,
    check_input,
    check_positive,
    check_samples,
    check_size,
    choose,
    is_traced,
)
from torchfuzzy.function import Function
from torchfuzzy.neighbours import BallTreeSearch, GridSearch, check_circles, radius_search
from torchfuzzy.rules import (
    ParsedRules,
    RuleText,
    about_rules,
    about_tensors,
    io_names,
    prune,
    register_rule_model,
)

# How a node's value learns from the samples assigned to it, and how nodes are combined.
NNC_MODES: dict[str, str] = {
    "mean": "eq 2.11 as printed: value = mean target (A/B), output = Σ A g / Σ B g",
    "first": "one sample per cluster (§8.2.3): a node keeps the target of the sample that made it",
    "wta": "winner takes all (§8.2.3): mean values, output from the most activated node alone",
    "max": "Ant-Q (§8.3.4): a node keeps the highest target assigned to it (element-wise)",
}


def _softmax_kernel():
    """The compiled local sum (:mod:`torchfuzzy._nnc_kernel`), or None where numba is
    missing or the kernel does not build (the torch path then runs)."""
    global _KERNEL
    if _KERNEL is None:
        try:
            from torchfuzzy._nnc_kernel import softmax_rows

            _KERNEL = softmax_rows
        except Exception:  # numba missing: the torch path is the same sum
            _KERNEL = False
    return _KERNEL or None


_KERNEL = None


@functools.cache
def _untraced(function):
    """``function`` wrapped by :func:`torch.compiler.disable`, made once."""
    return torch.compiler.disable(function)


def squared_distances(a: Tensor, b: Tensor) -> Tensor:
    """``|a_i - b_j|^2`` as ``(N, M)``, by explicit differences: exact, and adding the squares in
    the same order as a plain per-sample loop does, so both decide the radius test alike."""
    # One (N, M) pass per feature: far faster than reducing an (N, M, D) tensor over its last,
    # short dimension.
    total = (a[:, None, 0] - b[None, :, 0]).square()
    for d in range(1, a.shape[1]):
        total += (a[:, None, d] - b[None, :, d]).square()
    return total


def paired_squared_distances(a: Tensor, b: Tensor) -> Tensor:
    """``|a_i - b_i|^2`` as ``(N,)``, squares added in feature order like
    :func:`squared_distances`."""
    squares = (a - b).square()  # (N, D)
    total = squares[:, 0].clone()
    for d in range(1, a.shape[1]):
        total += squares[:, d]
    return total


def nearest_exact(x: Tensor, centers: Tensor) -> tuple[Tensor, Tensor]:
    """Exact nearest centre: ``(min |x_i - c_j|^2, argmin_j)`` with first-index ties, as
    :func:`squared_distances` would give, at the cost of one matrix product.

    The product form ``|x|^2 + |c|^2 - 2 x·c`` errs by at most ``delta``; a row whose two
    smallest product distances lie within ``2 delta`` of each other is recomputed exactly
    (rare), and the winner's distance is always recomputed exactly.
    """
    x_sq = x.square().sum(1)  # (C,)
    c_sq = centers.square().sum(1)  # (M,)
    d2 = torch.addmm(x_sq[:, None] + c_sq[None, :], x, centers.T, alpha=-2.0)  # (C, M)
    best, index = d2.min(1)
    if centers.shape[0] > 1:
        d2.scatter_(1, index[:, None], torch.inf)
        second = d2.amin(1)  # amin: no indices, several times faster than min
    else:
        second = torch.full_like(best, torch.inf)
    eps = torch.finfo(x.dtype).eps
    delta = 8.0 * (x.shape[1] + 2) * eps * (x_sq + c_sq.max())
    exact = paired_squared_distances(x, centers[index])
    ambiguous = (second - best <= 2.0 * delta).nonzero().squeeze(1)
    if ambiguous.numel():
        exact_rows, index_rows = squared_distances(x[ambiguous], centers).min(1)
        exact[ambiguous], index[ambiguous] = exact_rows, index_rows
    return exact, index


def nearest_within_grid(
    x: Tensor,
    centers: Tensor,
    radius: float,
    max_cells: int = 1 << 22,
    born: Tensor | None = None,
    now: Tensor | None = None,
) -> tuple[Tensor, Tensor] | None:
    """Exact nearest centre among those within ``radius``, through a uniform grid.

    NNC's learning nodes lie more than ``radius`` apart, so a grid of cells of side (just over)
    ``radius`` holds a handful of them per cell, and every node within ``radius`` of ``x`` lies in
    the ``3^D`` cells around ``x``'s own: each sample is compared with those few nodes instead
    of all ``M``.  Rows with no node nearby get distance ``inf``; a returned distance above
    ``radius`` is not necessarily the global minimum (NNC never needs it then).  Ties go to
    the lowest node index, as in a plain loop.  With ``born`` ``(M,)`` and ``now`` ``(N,)``
    (integer times), row ``i`` only considers the centres with ``born < now[i]`` (the leaders
    made before sample ``i`` within its chunk).  Returns ``None`` when the grid would be too
    large (many dimensions or a huge spread); the caller then uses :func:`nearest_exact`.
    """
    n_dim = x.shape[1]
    if 3**n_dim > 729:
        return None
    side = radius * (1.0 + 1e-5)  # a hair over the radius: rounding cannot skip a cell
    low = torch.minimum(x.amin(0), centers.amin(0))
    cell_x = ((x - low) / side).floor().long() + 1  # +1: neighbours at offset -1 stay >= 0
    cell_c = ((centers - low) / side).floor().long() + 1
    size = torch.maximum(cell_x.amax(0), cell_c.amax(0)) + 2  # (D,)
    if float(size.double().prod()) > max_cells:
        return None
    strides = torch.ones_like(size)
    strides[:-1] = size.flip(0).cumprod(0).flip(0)[1:]
    n_cells = int(size.prod())
    key_c = (cell_c * strides).sum(1)  # (M,)
    order = key_c.argsort(stable=True)  # node indices, ascending within each cell
    per_cell = torch.bincount(key_c, minlength=n_cells)
    start = per_cell.cumsum(0) - per_cell
    rank = torch.arange(len(order), device=x.device) - start[key_c[order]]
    m, k = centers.shape[0], int(per_cell.max())
    # per cell, its nodes' ids and coordinates in slots; empty slots hold a sentinel node
    # (index m) at infinity, so that whole rows are gathered at once (index_select of rows:
    # several times faster than gathering element by element)
    table = torch.full((n_cells, k), m, dtype=torch.long, device=x.device)
    table[key_c[order], rank] = order
    coords = centers.new_full((n_dim, n_cells, k), torch.inf)  # per feature: (cells, slots)
    coords[:, key_c[order], rank] = centers[order].T
    offsets = torch.cartesian_prod(*[torch.tensor([-1, 0, 1], device=x.device)] * n_dim)
    offsets = offsets.reshape(-1, n_dim)  # (3^D, D)
    neighbours = (cell_x * strides).sum(1)[:, None] + (offsets * strides).sum(1)  # (C, 3^D)
    # Only rows with a node in one of their cells need the gather: few, when the centres are
    # few and the samples many (a chunk's new leaders); the others have no node within reach.
    near = (per_cell > 0).index_select(0, neighbours.flatten()).view_as(neighbours).any(1)
    if not bool(near.any()):
        nowhere = x.new_full((x.shape[0],), torch.inf)
        return nowhere, torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
    if bool(near.all()):
        rows = None
    else:
        rows = near.nonzero().squeeze(1)
        x, neighbours = x[rows], neighbours[rows]
        now = None if now is None else now[rows]
    cells = neighbours.flatten()
    d2 = None
    for d in range(n_dim):  # squares added in feature order (no fused multiply-add)
        diff = coords[d].index_select(0, cells).view(x.shape[0], -1).sub_(x[:, None, d])
        d2 = diff.square_() if d2 is None else d2.add_(diff.square_())
    if born is not None:  # the sentinel is born at +inf: never valid
        birth = torch.full((n_cells, k), torch.iinfo(born.dtype).max, dtype=born.dtype,
                           device=x.device)  # fmt: skip
        birth[key_c[order], rank] = born[order]
        late = birth.index_select(0, cells).view(x.shape[0], -1) >= now[:, None]
        d2.masked_fill_(late, torch.inf)
    best, position = d2.min(1)
    rows_all = torch.arange(x.shape[0], device=x.device)
    index = table[neighbours[rows_all, position // k], position % k]
    # exact ties between two nodes go to the lower index, as in a plain loop (rare: recheck)
    d2.scatter_(1, position[:, None], torch.inf)
    tied = (d2.amin(1) == best) & torch.isfinite(best)
    if bool(tied.any()):
        tied_rows = tied.nonzero().squeeze(1)
        candidates = table.index_select(0, neighbours[tied_rows].flatten())
        candidates = candidates.view(tied_rows.numel(), -1)
        d2_rows = d2[tied_rows].scatter_(1, position[tied_rows, None], best[tied_rows, None])
        hits = torch.where(d2_rows == best[tied_rows, None], candidates, m)
        index[tied_rows] = hits.amin(1)
    if rows is not None:  # back to every row: no node within reach of the others
        best = best.new_full((near.shape[0],), torch.inf).index_copy_(0, rows, best)
        index = index.new_full((near.shape[0],), m).index_copy_(0, rows, index)
    return best, index.clamp_max(m - 1)


@register_rule_model("NNC")
class NNC(RuleText, Function):
    r"""Single-pass nearest-neighbourhood clustering function (eq 2.11):

    .. math::
        f(x) = \frac{\sum_l A^l \exp(-|x - x_0^l|^2 / \sigma_l^2)}
                    {\sum_l B^l \exp(-|x - x_0^l|^2 / \sigma_l^2) + \text{bias}}

    Training visits the samples once, in order: a sample farther than ``radius`` from every
    (learning) node creates a node at itself; otherwise it is assigned to its nearest node,
    which updates that node's value as ``mode`` says (:data:`NNC_MODES`).  Nodes never move.
    ``bias > 0`` is the biased activation of §8.3.3: far from every node the output falls to 0
    instead of extrapolating the nearest node.  :meth:`add_nodes` adds fixed-value nodes with
    their own ``σ`` (the zero-value wall nodes of §8.3.5); they take no samples.

    Inference sums each query's nearby nodes only (``cutoff``) on the CPU, found through a
    grid of cells by a compiled kernel that sums them as it finds them
    (:class:`~torchfuzzy.neighbours.GridSearch`: up to six grid dimensions, an angle for
    each of the ``circles``, and each other input), or by scikit-learn's ball tree (more
    dimensions, or numba missing); on other devices, and for small problems, it sums every
    node.

    The fast training path is exact: per chunk of samples it finds the nearest existing
    node for all of them at once and runs the only sequential part — which of the
    uncovered samples become leaders of new nodes — over a precomputed boolean
    neighbourhood matrix.

    Args:
        in_features: input size.
        out_features: output (value) size.
        radius: cluster radius (Euclidean, in input units).
        sigma: smoothing ``σ`` of the learned nodes.
        mode: ``"mean"``, ``"first"``, ``"wta"`` or ``"max"``.
        bias: added to the total activation (0 reproduces eq 2.11 exactly).
        chunk_size: the most samples per vectorised step of ``partial_fit``.
        cutoff: inference sums, for each query, the nodes within ``cutoff · σ_l`` of it and
            leaves out the rest, each of activation below ``e^{-cutoff²}`` (2.3e-16 at the
            default 6); a query for which the left-out nodes together could move the output
            by more than ``1e-6 · max |v|`` (:attr:`LOCAL_TOLERANCE`: a query far from every
            node) is summed over every node.  So every output lies within ``1e-6 · max |v|``
            of eq 2.11 over all nodes.  ``None``: always every node.  Small problems (under
            512 nodes or 64 queries) are always summed densely.
        circles: pairs ``(i, j)`` of inputs that hold the sine and cosine of one angle (as
            the features ``(sin q, cos q)`` of a joint angle): the grid then runs over the
            angle, which bounds the pair's distance, instead of over the two inputs.  It
            changes which search finds the neighbours, not what they are.

    Shape:
        ``(*, in_features)`` → ``(*, out_features)``

    Attributes:
        centers: ``(M, in_features)`` node centres (empty before ``fit``).
        values: ``(M, out_features)`` node values (``A/B`` in mode ``mean``).
        counts: ``(M,)`` samples assigned to each node (``B``).
        sigmas: ``(M,)`` each node's ``σ``.
        fixed: ``(M,)`` bool, nodes added by :meth:`add_nodes`.
        assigned: ``(N,)`` the node each sample of the last :meth:`fit` (or
            :meth:`partial_fit` from no nodes) went to, leaders their own; else None.

    Example:
        >>> x = torch.rand(1000, 2) * 6 - 3; y = x.norm(dim=1, keepdim=True)
        >>> nnc = NNC(2, 1, radius=0.5, sigma=0.4).fit(x, y)
        >>> nnc(torch.zeros(1, 2)).shape
        torch.Size([1, 1])
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        radius: float,
        sigma: float,
        mode: str = "mean",
        bias: float = 0.0,
        chunk_size: int = 16384,
        cutoff: float | None = 6.0,
        circles: Sequence[tuple[int, int]] = (),
        device=None,
        dtype=None,
    ) -> None:
        super().__init__(in_features, out_features)
        self.radius = check_positive(radius, "radius")
        self.sigma = check_positive(sigma, "sigma")
        choose(mode, NNC_MODES, "NNC mode")
        self.mode = mode
        self.bias = check_positive(bias, "bias", allow_zero=True)
        self.chunk_size = check_size(chunk_size, "chunk_size")
        self.cutoff = None if cutoff is None else check_positive(cutoff, "cutoff")
        self.circles = check_circles(circles, in_features)
        dtype = dtype or torch.get_default_dtype()
        kw = {"device": device, "dtype": dtype}
        self.register_buffer("centers", torch.empty(0, in_features, **kw))
        self.register_buffer("values", torch.empty(0, out_features, **kw))
        self.register_buffer("counts", torch.empty(0, **kw))
        self.register_buffer("sigmas", torch.empty(0, **kw))
        self.register_buffer("fixed", torch.empty(0, dtype=torch.bool, device=device))
        self.assigned: Tensor | None = None

    @property
    def n_nodes(self) -> int:
        return self.centers.shape[0]

    def reset(self) -> NNC:
        """Forget every node."""
        for name in ("centers", "values", "counts", "sigmas", "fixed"):
            buf = getattr(self, name)
            setattr(self, name, buf.new_empty((0, *buf.shape[1:])))
        self.assigned = None
        return self

    def get_extra_state(self) -> dict[str, object]:
        # the settings that change what the stored nodes mean
        return {"mode": self.mode, "bias": self.bias}

    def set_extra_state(self, state: dict[str, object]) -> None:
        for key in ("mode", "bias"):
            if key in state and state[key] != getattr(self, key):
                raise ValueError(
                    f"this state_dict was saved from an NNC with {key}={state[key]!r}, but this "
                    f"NNC has {key}={getattr(self, key)!r}: its nodes would mean something "
                    f"else; build the NNC with {key}={state[key]!r}"
                )

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, errors
    ):
        problem = self._stored_nodes_problem(state_dict, prefix)
        if problem:  # torch's load_state_dict raises with it, naming the module
            errors.append(problem)
            return
        # The node count is learned, so adopt the stored sizes before the usual copy.
        for name in ("centers", "values", "counts", "sigmas", "fixed"):
            stored = state_dict.get(prefix + name)
            if stored is not None:
                buf = getattr(self, name)
                setattr(self, name, buf.new_empty(stored.shape))
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, errors
        )
        extra = prefix + "_extra_state"
        if extra not in state_dict and extra in missing_keys:
            missing_keys.remove(extra)  # saved before the settings were stored: nothing to check

    def _stored_nodes_problem(self, state_dict, prefix: str) -> str | None:
        """What makes stored nodes unusable (``None``: nothing): shapes that disagree with
        each other or with this NNC's sizes, non-finite centres or values, widths that are
        not positive, negative counts."""
        stored = {n: state_dict.get(prefix + n) for n in ("centers", "values", "counts",
                                                          "sigmas", "fixed")}  # fmt: skip
        if any(v is None for v in stored.values()):
            return None  # the usual missing-key report
        if not all(isinstance(v, Tensor) for v in stored.values()):
            return "NNC nodes must be tensors"
        m = stored["centers"].shape[0] if stored["centers"].dim() == 2 else -1
        expected = {"centers": (m, self.in_features), "values": (m, self.out_features),
                    "counts": (m,), "sigmas": (m,), "fixed": (m,)}  # fmt: skip
        for name, shape in expected.items():
            if tuple(stored[name].shape) != shape:
                return (f"NNC {name} of shape {tuple(stored[name].shape)} does not fit "
                        f"{self.in_features} inputs, {self.out_features} outputs and "
                        f"{max(m, 0)} nodes")  # fmt: skip
        if stored["fixed"].dtype != torch.bool:
            return "NNC fixed must be a bool tensor"
        for name in ("centers", "values", "sigmas", "counts"):
            if not stored[name].is_floating_point() or not bool(stored[name].isfinite().all()):
                return f"NNC {name} must be finite floating-point values"
        if bool((stored["sigmas"] <= 0).any()):
            return "NNC sigmas must be positive"
        if bool((stored["counts"] < 0).any()):
            return "NNC counts must not be negative"
        return None

    # ------------------------------------------------------------------ training
    def fit(self, x: Tensor, y: Tensor) -> NNC:
        """Forget all nodes, then learn ``(x, y)`` in one pass; returns ``self``."""
        return self.reset().partial_fit(x, y)

    @torch.no_grad()
    def partial_fit(self, x: Tensor, y: Tensor) -> NNC:
        """Learn ``x (*, in_features)``, ``y (*, out_features)`` in one pass, in order, on top of
        the nodes already there; returns ``self``."""
        x, y = check_samples(x, y, self.in_features, self.out_features, self.dtype, self.device)
        # Chunks start small and grow while few samples of a chunk are far from every node:
        # the sequential leader search costs O(uncovered^2) per chunk, the rest O(chunk).
        start, size = 0, min(256, self.chunk_size)
        assigned, empty = [], self.n_nodes == 0
        while start < x.shape[0]:
            uncovered, node = self._learn_chunk(x[start : start + size], y[start : start + size])
            assigned.append(node)
            start += size
            size = min(self.chunk_size, max(64, 256 * size // max(uncovered, 1)))
        self.assigned = torch.cat(assigned) if empty and assigned else None
        return self

    @torch.no_grad()
    def refit_values(self, y: Tensor) -> NNC:
        """The node values :meth:`fit` would learn from the last fit's inputs with targets
        ``y`` instead — its nodes depend on the inputs alone — from the samples' nodes
        (:attr:`assigned`), without searching again: mode ``max`` only (its maximum does
        not depend on the order the samples come in; the means of the other modes do, at
        the last bit).  Returns ``self``."""
        if self.mode != "max":
            raise ValueError(
                f"refit_values keeps mode 'max' exact; this NNC's mode is {self.mode!r}"
            )
        assigned = self.assigned
        if assigned is None or bool(self.fixed.any()):
            raise NotFittedError("refit_values needs a fit (and no fixed nodes added since)")
        y = check_finite(check_input(y, self.out_features, "y", self.dtype, self.device), "y")
        if y.shape != (assigned.shape[0], self.out_features):
            raise ValueError(
                f"y must have shape ({assigned.shape[0]}, {self.out_features}): one target "
                f"per sample of the last fit, got {tuple(y.shape)}"
            )
        index = assigned[:, None].expand(-1, self.out_features)
        self.values = torch.full_like(self.values, -torch.inf).scatter_reduce(0, index, y, "amax")
        return self

    def _learn_chunk(self, x: Tensor, y: Tensor) -> tuple[int, Tensor]:
        """Learn one chunk exactly as the per-sample loop would; returns how many of its samples
        were farther than the radius from every existing node, and each sample's node."""
        n = x.shape[0]
        r2 = self.radius**2
        inf = x.new_tensor(torch.inf)
        learning = (~self.fixed).nonzero().squeeze(1)  # indices of nodes that take samples
        if learning.numel():
            centers = self.centers[learning]
            found = self._nearest_by_search(x, centers)
            if found is None:
                found = nearest_within_grid(x, centers, self.radius)
            d_old, j_old = found if found is not None else nearest_exact(x, centers)  # (C,)
            j_old = learning[j_old]
        else:
            d_old, j_old = inf.expand(n), torch.zeros(n, dtype=torch.long, device=x.device)

        # The sequential part: a sample uncovered by the existing nodes becomes a leader
        # unless an earlier leader of this chunk lies within the radius.
        candidates = (d_old > r2).nonzero().squeeze(1)  # time-ordered
        leaders = candidates[:0]
        if candidates.numel():
            near = (squared_distances(x[candidates], x[candidates]) <= r2).cpu().numpy()
            open_ = np.ones(len(near), dtype=bool)
            picked = []
            for i in range(len(near)):
                if open_[i]:
                    picked.append(i)
                    open_ &= ~near[i]
            leaders = candidates[torch.as_tensor(picked, device=x.device)]

        # Nearest node at each sample's own time: existing nodes, or leaders made before it.
        first_new = self.n_nodes
        if leaders.numel():
            # the nearest leader made before each sample: only one within the radius can
            # matter (a covered sample's older node lies within it; an uncovered non-leader
            # has an earlier leader within it), so the grid search is exact here
            now = torch.arange(n, device=x.device)
            found = nearest_within_grid(x, x[leaders], self.radius, born=leaders, now=now)
            if found is None:
                d_new = squared_distances(x, x[leaders])  # (C, L)
                d_new = d_new.masked_fill(leaders[None, :] >= now[:, None], torch.inf)
                d_new, j_new = d_new.min(1)
            else:
                d_new, j_new = found
            node = torch.where(d_new < d_old, first_new + j_new, j_old)  # ties: the older node
        else:
            node = j_old
        node[leaders] = first_new + torch.arange(leaders.numel(), device=x.device)
        is_leader = torch.zeros(n, dtype=torch.bool, device=x.device)
        is_leader[leaders] = True

        # Grow the node tables, then fold the assigned (non-leader) samples in.
        n_new = leaders.numel()
        self.centers = torch.cat([self.centers, x[leaders]])
        self.values = torch.cat([self.values, y[leaders]])
        self.counts = torch.cat([self.counts, x.new_ones(n_new)])
        self.sigmas = torch.cat([self.sigmas, x.new_full((n_new,), self.sigma)])
        self.fixed = torch.cat([self.fixed, self.fixed.new_zeros(n_new)])
        assigned, targets = node[~is_leader], y[~is_leader]
        if not assigned.numel():
            return candidates.numel(), node
        added = torch.zeros_like(self.counts).index_add_(
            0, assigned, torch.ones_like(assigned, dtype=x.dtype)
        )
        if self.mode in ("mean", "wta"):
            sums = torch.zeros_like(self.values).index_add_(0, assigned, targets)
            total = self.counts + added
            touched = (added > 0)[:, None]
            mean = (self.values * self.counts[:, None] + sums) / total[:, None]
            self.values = torch.where(touched, mean, self.values)
        elif self.mode == "max":
            index = assigned[:, None].expand(-1, self.out_features)
            self.values = self.values.scatter_reduce(0, index, targets, "amax", include_self=True)
        self.counts = self.counts + added
        return candidates.numel(), node

    def _nearest_by_search(self, x: Tensor, centers: Tensor) -> tuple[Tensor, Tensor] | None:
        """The nearest of ``centers`` within the radius of each row of ``x`` — squared
        distance (``inf``: none) and index, ties to the lowest — through the compiled grid
        (:class:`~torchfuzzy.neighbours.GridSearch`, measuring in ``x``'s precision as
        :func:`nearest_exact` does, float32 or float64 on the CPU), or None where it does
        not apply."""
        if x.dtype not in (torch.float32, torch.float64) or x.device.type != "cpu":
            return None
        if centers.shape[0] < 64:
            return None
        points = centers.numpy()
        search = radius_search(points, self.radius, self.circles, points.dtype)
        if not isinstance(search, GridSearch):
            return None
        best, index = search.nearest(x.contiguous().numpy())
        return torch.from_numpy(-best), torch.from_numpy(index.clip(0))

    @torch.no_grad()
    def add_nodes(self, centers: Tensor, values: Tensor, sigma: float | None = None) -> NNC:
        """Add fixed-value nodes (e.g. zero-value wall nodes at collision states, §8.3.5).

        They keep their value, take no training samples and use their own ``sigma``
        (default: the module's).  Returns ``self``.
        """
        centers, values = check_samples(
            centers, values, self.in_features, self.out_features, self.dtype, self.device
        )
        sigma = self.sigma if sigma is None else check_positive(sigma, "sigma")
        k = centers.shape[0]
        self.centers = torch.cat([self.centers, centers])
        self.values = torch.cat([self.values, values])
        self.counts = torch.cat([self.counts, centers.new_ones(k)])
        self.sigmas = torch.cat([self.sigmas, centers.new_full((k,), sigma)])
        self.fixed = torch.cat([self.fixed, self.fixed.new_ones(k)])
        return self

    # ----------------------------------------------------------------- inference
    def node_logits(self, x: Tensor) -> Tensor:
        """Log activation ``-|x - x_0^l|^2 / σ_l^2`` of every node, ``(N, M)``."""
        # |x|^2 + |c|^2 - 2 x·c: no square root, so the gradient is finite at a node centre
        d2 = x.square().sum(1, keepdim=True) + self.centers.square().sum(1) - 2 * x @ self.centers.T
        return -d2.clamp_min(0) / self.sigmas.square()  # (N, M)

    def _weights(self, logits: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised node weights ``(N, K)`` and the values ``(N or 1, K, O)`` they weigh.

        The weight of a node is ``B^l g_l`` (modes mean, wta) or ``g_l`` (first, max), divided
        by the total plus ``bias``.  It is a softmax over the nodes and a "bias node" of
        constant activation ``bias``, so it never divides 0 by 0, however far x lies.
        """
        if self.mode == "wta":
            winner = logits.argmax(1)  # (N,)
            logits = logits.gather(1, winner[:, None]) + self.counts[winner, None].log()
            values = self.values[winner][:, None, :]  # (N, 1, O)
        else:
            if self.mode == "mean":
                logits = logits + self.counts.log()
            values = self.values[None]  # (1, M, O)
        if self.bias > 0:
            bias = logits.new_full((logits.shape[0], 1), float(np.log(self.bias)))
            return torch.cat([logits, bias], 1).softmax(1)[:, :-1], values
        return logits.softmax(1), values

    def _combine(self, logits: Tensor) -> Tensor:
        weights, values = self._weights(logits)
        return (weights[:, :, None] * values).sum(1)  # (N, O)

    def forward_flat(self, x: Tensor) -> Tensor:
        if self.n_nodes == 0:
            raise NotFittedError("NNC has no nodes yet; call fit(x, y) or partial_fit(x, y) first")
        if not is_traced(x):  # a non-finite input has no nearest node, and the two
            check_finite(x, "x")  # inference paths below would answer it differently
        small = self.n_nodes < 512 or x.shape[0] < 64
        if self.cutoff is None or small or x.device.type != "cpu":
            return self.forward_dense(x)
        return self._forward_local(x)

    #: rows of an ``(N, M)`` node-activation block: about a million entries, which stay in
    #: the cache through the block's few elementwise passes (a block that spills to memory
    #: is several times slower); each row is computed alone, so the split changes nothing
    BLOCK_ENTRIES = 1 << 20

    def _blocks(self, x: Tensor) -> list[Tensor]:
        return x.split(max(1, self.BLOCK_ENTRIES // self.n_nodes))

    def forward_dense(self, x: Tensor) -> Tensor:
        """Eq 2.11 over every node (the exact reference of the local evaluation)."""
        blocks = self._blocks(x)
        if len(blocks) == 1:
            return self._combine(self.node_logits(x))
        return torch.cat([self._combine(self.node_logits(b)) for b in blocks])

    #: the local evaluation's guarantee: each output lies within this share of ``max |v|``
    #: of the sum over every node
    LOCAL_TOLERANCE = 1e-6

    def _search(self, dtype: torch.dtype = torch.float64) -> GridSearch | BallTreeSearch:
        """The neighbour search over the nodes within ``cutoff · max σ`` — the grid where it
        applies (and numba builds), measuring in ``dtype``, else scikit-learn's ball tree —
        rebuilt when the nodes change."""
        key = (self.centers.data_ptr(), self.n_nodes, float(self.sigmas.max()), self.cutoff,
               self.circles)  # fmt: skip
        cached = getattr(self, "_searches", None)
        if cached is None or cached[0] != key:
            self._searches = cached = (key, {})
        if dtype not in cached[1]:
            points = self.centers.detach().cpu().to(dtype).numpy()
            cached[1][dtype] = radius_search(points, self.cutoff * key[2], self.circles,
                                             points.dtype)  # fmt: skip
        return cached[1][dtype]

    def _forward_local(self, x: Tensor) -> Tensor:
        # the searches and the numba kernels are not traceable: under torch.compile this
        # path runs as it is, between the compiled parts (a graph break).  The untraced
        # wrapper is made on first need: making it imports torch._dynamo, 1.7 s of every
        # start otherwise
        if torch.compiler.is_compiling():
            return _untraced(NNC._local_sum)(self, x)
        return self._local_sum(x)

    def _local_sum(self, x: Tensor) -> Tensor:
        """Eq 2.11 over the nodes within ``cutoff · max σ`` of each query (see ``cutoff`` in
        the class docstring), found by :meth:`_search` (or the dense sum, where a probe of
        the queries finds more than an eighth of the nodes near each).  Where no gradient
        is asked for, the grid sums each query's neighbours as it finds them; otherwise its
        neighbours come as CSR rows.  A row whose left-out nodes could move its output by
        more than :attr:`LOCAL_TOLERANCE` of ``max |v|`` — a query far from every node — is
        summed over every node instead.
        """
        n, m = x.shape[0], self.n_nodes
        search = self._search()
        points = x.detach().cpu().contiguous().numpy()
        # where the neighbourhoods are not sparse (σ wide against the data's spread) the
        # dense sum is faster: probe a few queries first
        probe = np.ascontiguousarray(points[:: max(1, n // 64)])
        if search.counts(probe).sum() > len(probe) * m / 8:
            return self.forward_dense(x)
        # the softmax branch below, in one compiled pass, where no gradient is asked for
        plain = self.mode != "wta" and x.device.type == "cpu"
        grad = torch.is_grad_enabled() and (x.requires_grad or self.values.requires_grad)
        kernel = _softmax_kernel() if plain and not grad else None
        shift = self.counts.log() if self.mode == "mean" else self.counts.new_zeros(m)
        if kernel is not None and isinstance(search, GridSearch):
            array = lambda t: t.detach().double().numpy()  # noqa: E731
            out, kept, per_row = search.softmax(
                points, array(self.sigmas.square()), array(shift), array(self.values), self.bias
            )  # fmt: skip
            out, kept = torch.from_numpy(out).to(x.dtype), torch.from_numpy(kept).to(x.dtype)
            return self._dense_where_loose(x, out, kept, torch.from_numpy(per_row == 0))
        indptr_np, indices_np = search.rows(points)
        indptr = torch.from_numpy(indptr_np).to(x.device)
        per_row = indptr[1:] - indptr[:-1]
        if kernel is not None:
            out, kept = kernel(
                x, self.centers, self.sigmas, shift, self.values, self.bias, indptr_np,
                indices_np,
            )  # fmt: skip
            return self._dense_where_loose(x, out, kept, per_row == 0)
        row, node, logits = self._csr_logits(x, per_row, indices_np)
        out = x.new_zeros(n, self.out_features)
        if self.mode == "wta":
            # the winner: the most activated neighbour (σ-scaled), weighted with its count
            best = x.new_full((n,), -torch.inf).scatter_reduce(0, row, logits, "amax")
            is_best = logits == best[row]
            winner = torch.full((n,), m, dtype=torch.long, device=x.device)
            winner = winner.scatter_reduce(0, row[is_best], node[is_best], "amin")
            found = winner < m
            w = (best[found] + self.counts[winner[found]].log()).exp()
            scale = w / (w + self.bias)
            out[found] = scale[:, None] * self.values[winner[found]]
            kept = torch.zeros(n, dtype=x.dtype, device=x.device)
            kept[found] = w
            # the winner must lie within the cutoff of its own σ to be the dense winner
            loose = ~found | (best < -(self.cutoff**2))
        else:
            g, total, top = self._csr_softmax(logits, row, n)
            numerator = out.index_add_(0, row, g[:, None] * self.values[node])
            out, kept = self._csr_outputs(numerator, total, top)
            loose = per_row == 0
        return self._dense_where_loose(x, out, kept, loose)

    def _csr_logits(
        self, x: Tensor, per_row: Tensor, indices: np.ndarray
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The neighbours of each query as CSR rows (``per_row`` neighbours each, their
        nodes ``indices``) → each entry's query row, node and logit ``−d² / σ²`` (``+ log
        count`` in mode ``mean``)."""
        node = torch.from_numpy(indices).to(device=x.device, dtype=torch.long)
        row = torch.repeat_interleave(torch.arange(x.shape[0], device=x.device), per_row)
        dist2 = (x[row] - self.centers[node]).square().sum(-1)
        logits = -dist2 / self.sigmas[node].square()
        if self.mode == "mean":
            logits = logits + self.counts[node].log()
        return row, node, logits

    @staticmethod
    def _csr_softmax(logits: Tensor, row: Tensor, n: int) -> tuple[Tensor, Tensor, Tensor]:
        """A softmax per query row over its entries, shifted by the row's largest logit
        ``top`` (0 where a row has none): each entry's ``exp(logit − top)``, each row's sum
        of them, and ``top``."""
        top = logits.new_full((n,), -torch.inf).scatter_reduce(0, row, logits, "amax")
        top = torch.where(torch.isfinite(top), top, 0.0)
        g = (logits - top[row]).exp()
        return g, logits.new_zeros(n).index_add_(0, row, g), top

    def _csr_outputs(self, numerator: Tensor, total: Tensor, top: Tensor) -> tuple[Tensor, Tensor]:
        """Eq 2.11's quotient from a row's weighted sum ``numerator`` and weight ``total``
        (both shifted by ``top``), the bias shifted alike; and the activation the row kept."""
        denominator = total + self.bias * (-top).exp()
        safe = torch.where(denominator > 0, denominator, 1.0)
        out = numerator / (safe[:, None] if numerator.dim() == 2 else safe)
        return out, total * top.exp()

    def _dense_where_loose(
        self,
        x: Tensor,
        out: Tensor,
        kept: Tensor,
        loose: Tensor,
        dense: Callable[[Tensor], Tensor] | None = None,
    ) -> Tensor:
        """The local outputs ``out``, summed over every node instead (``dense(rows)``, by
        default :meth:`forward_dense` of those rows' queries) in the rows ``loose`` and in
        those whose neighbours' activation ``kept`` is too small for the left-out nodes
        (each beyond ``cutoff · σ``) to be negligible."""
        weight = float(self.counts.sum()) if self.mode == "mean" else float(self.n_nodes)
        left_out = weight * float(np.exp(-(self.cutoff**2)))
        loose = loose | (2 * left_out > self.LOCAL_TOLERANCE * (kept + self.bias))
        if bool(loose.any()):
            rows = loose.nonzero().squeeze(1)
            out[rows] = self.forward_dense(x[rows]) if dense is None else dense(rows)
        return out

    def forward_columns(self, x: Tensor, values: Tensor, column: Tensor) -> Tensor:
        """Eq 2.11 with the node values ``values`` ``(M, C)`` in place of the learnt ones,
        query ``i`` reading column ``column[i]``: ``(N,)``.  The weights are the NNC's own
        (its nodes, σs, counts and bias); only the values differ — the form of a critic
        whose node values depend on a goal, one column per goal, each query asking for its
        own (:class:`~torchfuzzy.control.GoalCritic`).  The same sum as ``forward`` with
        ``values`` as the NNC's values, column by column (within the local evaluation's
        tolerance, tested), without the ``(N, C)`` output: queries sum their neighbours'
        own column only.  Not differentiable (inference); modes but ``wta``."""
        if self.n_nodes == 0:
            raise NotFittedError("NNC has no nodes yet; call fit(x, y) or partial_fit(x, y) first")
        if self.mode == "wta":
            raise ValueError("forward_columns weighs every nearby node: not for mode 'wta'")
        check_finite(x, "x")
        n, m = x.shape[0], self.n_nodes
        if values.dim() != 2 or values.shape[0] != m:
            raise ValueError(f"values must have shape ({m}, C), got {tuple(values.shape)}")
        if column.shape != (n,) or column.dtype.is_floating_point:
            raise ValueError(f"column must be ({n},) integer indices, got {tuple(column.shape)}")
        if n and (int(column.min()) < 0 or int(column.max()) >= values.shape[1]):
            raise ValueError(f"column indices must lie in [0, {values.shape[1]})")
        values = values.to(x)
        with torch.no_grad():
            if self.cutoff is None or x.device.type != "cpu" or n == 0:
                return self._dense_columns(x, values, column)
            indptr, indices = self._search().rows(x.detach().cpu().contiguous().numpy())
            per_row = torch.from_numpy(np.diff(indptr)).to(x.device)
            row, node, logits = self._csr_logits(x, per_row, indices)
            g, total, top = self._csr_softmax(logits, row, n)
            numerator = x.new_zeros(n).index_add_(0, row, g * values[node, column[row]])
            out, kept = self._csr_outputs(numerator, total, top)
            dense = lambda rows: self._dense_columns(x[rows], values, column[rows])  # noqa: E731
            return self._dense_where_loose(x, out, kept, per_row == 0, dense)

    def _dense_columns(self, x: Tensor, values: Tensor, column: Tensor) -> Tensor:
        """:meth:`forward_columns` over every node, in blocks of rows."""
        parts = []
        for rows in torch.arange(x.shape[0], device=x.device).split(
            max(1, self.BLOCK_ENTRIES // self.n_nodes)
        ):
            weights, _ = self._weights(self.node_logits(x[rows]))  # (R, M)
            parts.append((weights * values[:, column[rows]].T).sum(1))
        return torch.cat(parts) if parts else x.new_zeros(0)

    def nearest(self, x: Tensor) -> Tensor:
        """Index ``(*,)`` of the most activated node for each input."""
        x = self.check_input(x)
        flat = x.reshape(-1, self.in_features)
        local = self._nearest_local(flat)
        return (self._nearest_dense(flat) if local is None else local).reshape(x.shape[:-1])

    def _nearest_dense(self, x: Tensor) -> Tensor:
        """:meth:`nearest` over every node, block by block."""
        return torch.cat([self.node_logits(b).argmax(1) for b in self._blocks(x)])

    def _nearest_local(self, x: Tensor) -> Tensor | None:
        """:meth:`nearest` among each row's nodes within ``cutoff · max σ`` (the grid's
        kernel: differences, in ``x``'s precision), where it applies: on the CPU.  A node outside
        has a logit below ``−cutoff²``; a row whose best neighbour's is lower too is
        settled over every node."""
        grid = self.cutoff is not None and self.n_nodes >= 512 and x.shape[0] >= 64
        if not (grid and x.dtype in (torch.float32, torch.float64) and x.device.type == "cpu"):
            return None
        search = self._search(x.dtype)
        if not isinstance(search, GridSearch):
            return None
        square = self.sigmas.square().numpy()
        best, index = search.nearest(x.contiguous().numpy(), square)
        index = torch.from_numpy(index)
        loose = torch.from_numpy(~(best >= -(self.cutoff**2))).nonzero().squeeze(1)
        if loose.numel():
            index[loose] = self._nearest_dense(x[loose])
        return index

    # --------------------------------------------------------------------- rules
    def rules(
        self,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        labels: int | Sequence[str] | None = None,
        x: Tensor | None = None,
        min_firing: float = 0.0,
    ):
        """One rule per node; with data ``x`` each node's mean normalised activation is
        measured and nodes below ``min_firing`` are pruned.

        A term ``x1 is about c (±s)`` contributes ``exp(-(x1 - c)^2 / s^2)`` to the
        node's activation; ``(count B)`` is the node's sample count.
        """
        if self.n_nodes == 0:
            raise NotFittedError("NNC has no nodes yet; call fit(x, y) first")
        firing = None
        if x is not None:
            x = check_finite(check_input(x, self.in_features, "x", self.dtype, self.device), "x")
            logits = self.node_logits(x.reshape(-1, self.in_features))
            if self.mode == "mean":
                logits = logits + self.counts.log()
            firing = logits.softmax(1).double().mean(0).tolist()
        counts = self.counts.double().tolist()
        attributes = [
            {"count": c, **({"fixed": True} if f else {})}
            for c, f in zip(counts, self.fixed.tolist())
        ]
        rules = about_rules(
            self.centers,
            self.sigmas[:, None].expand(-1, self.in_features),
            self.values,
            *io_names(self, input_names, output_names),
            labels,
            attributes,
            firing,
        )
        return prune(rules, min_firing)

    def rule_settings(self) -> dict[str, object]:
        settings = {
            "mode": self.mode,
            "radius": repr(self.radius),
            "sigma": repr(self.sigma),
            "bias": repr(self.bias),
        }
        if self.circles:  # the search's, kept so that a model read back searches as fast
            settings["circles"] = [f"{i}:{j}" for i, j in self.circles]
        return settings

    @classmethod
    def from_parsed_rules(cls, parsed: ParsedRules) -> NNC:
        centers, widths, values, _, _ = about_tensors(parsed)
        if not torch.allclose(widths, widths[:, :1].expand_as(widths)):
            raise ValueError("NNC rules must use one width for every input of a node")
        try:
            s = parsed.settings
            module = cls(
                centers.shape[1],
                values.shape[1],
                radius=float(s["radius"]),
                sigma=float(s["sigma"]),
                mode=s["mode"],
                bias=float(s["bias"]),
                circles=[pair.split(":") for pair in s.get("circles", "").split(",") if pair],
                dtype=torch.float64,
            )
        except KeyError as missing:
            raise ValueError(f"NNC rule text header lacks {missing.args[0]}=…") from None
        counts = [float(r.attributes.get("count", 1.0)) for r in parsed.rules]
        fixed = [bool(r.attributes.get("fixed", False)) for r in parsed.rules]
        module.centers = centers
        module.values = values
        module.counts = torch.tensor(counts, dtype=torch.float64)
        module.sigmas = widths[:, 0].clone()
        module.fixed = torch.tensor(fixed, dtype=torch.bool)
        return module

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, out_features={self.out_features}, "
            f"radius={self.radius}, sigma={self.sigma}, mode={self.mode!r}, bias={self.bias}, "
            f"n_nodes={self.n_nodes}" + (f", circles={self.circles}" if self.circles else "")
        )
