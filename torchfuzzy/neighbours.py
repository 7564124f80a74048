"""Fixed-radius neighbour searches over an :class:`~torchfuzzy.NNC`'s node centres, for its
local inference: every node within ``R`` of each query.

- :class:`GridSearch`: a uniform grid of cells over the inputs — over an angle for each
  declared *circle* (a pair of inputs ``(sin θ, cos θ)``, as a joint angle's features), over
  the input itself for every other input — searched by a compiled kernel, queries in
  parallel, which can sum eq 2.11 over the neighbours as it finds them
  (:meth:`GridSearch.softmax`).  Built where the grid has at most :data:`GRID_DIMS`
  dimensions and numba is installed.
- :class:`BallTreeSearch`: scikit-learn's ball tree, for any number of dimensions: the
  fallback, and the reference the grid is tested against.

Both give each query's neighbours as CSR rows (``indptr``, ``indices``).  The grid's rows
list the nodes in one order, the same for every query (:attr:`GridSearch.rank`), which is
the order the sums add them in.  :func:`radius_search` builds the one that applies.

Example:
    >>> import torch
    >>> q = torch.rand(500, 2, dtype=torch.float64) * 6 - 3  # two joint angles
    >>> x = torch.cat([q.sin(), q.cos()], 1)
    >>> search = radius_search(x.numpy(), 0.3, circles=[(0, 2), (1, 3)])
    >>> indptr, indices = search.rows(x[:5].numpy())
    >>> type(search).__name__, len(indptr)
    ('GridSearch', 6)
"""

from __future__ import annotations

import math

import numpy as np

#: the most grid dimensions (circles + other inputs) a :class:`GridSearch` is built for:
#: a query visits about ``5^G`` cells
GRID_DIMS = 6
#: the most cells a grid holds: its table of cell starts is dense, so at most this many,
#: and at most ``8 M`` for ``M`` nodes (a grid is built for every chunk NNC learns); beyond,
#: its cells grow
GRID_CELLS = 1 << 21


def chord_reach(radius: float, off_circle: float) -> float:
    """The largest angle between two points of a circle-pair within Euclidean distance
    ``radius`` of each other, when both lie within ``off_circle`` of the unit circle.

    Two points at radii ``r1, r2`` and angle ``Δ`` apart are ``|u − v|² = (r1 − r2)² +
    4 r1 r2 sin²(Δ/2) ≥ 4 (1 − ε)² sin²(Δ/2)`` apart, and the pair's distance is at most
    the whole inputs' distance: ``Δ ≤ 2 asin(R / (2 (1 − ε)))``, or ``π`` (no bound).
    """
    if off_circle >= 0.5:
        return math.pi
    bound = radius / (2.0 * (1.0 - off_circle))
    return math.pi if bound >= 1.0 else 2.0 * math.asin(bound)


def off_circle(points: np.ndarray, sines: np.ndarray, cosines: np.ndarray) -> float:
    """The farthest any pair ``(points[:, s], points[:, c])`` lies from the unit circle."""
    if not len(sines) or not len(points):
        return 0.0
    radii = np.hypot(points[:, sines].astype(np.float64), points[:, cosines].astype(np.float64))
    return float(np.abs(radii - 1.0).max())


def check_circles(circles, in_features: int) -> tuple[tuple[int, int], ...]:
    """``circles`` as a tuple of ``(sin, cos)`` input pairs, each input in at most one."""
    pairs = tuple(tuple(int(i) for i in pair) for pair in circles)
    seen: set[int] = set()
    for pair in pairs:
        if len(pair) != 2:
            raise ValueError(f"each circle is a pair of inputs (sin, cos), got {pair}")
        for i in pair:
            if not 0 <= i < in_features:
                raise ValueError(
                    f"circle {pair} names input {i}; the inputs are 0..{in_features - 1}"
                )
            if i in seen:
                raise ValueError(f"input {i} is in two circles (or twice in one): {pairs}")
            seen.add(i)
    return pairs


class BallTreeSearch:
    """Every node within ``radius`` of each query, by scikit-learn's ball tree."""

    def __init__(self, centers: np.ndarray, radius: float) -> None:
        from sklearn.neighbors import NearestNeighbors

        self.radius = float(radius)
        self.tree = NearestNeighbors(radius=self.radius, algorithm="ball_tree")
        self.tree.fit(np.asarray(centers, np.float64))

    def counts(self, points: np.ndarray) -> np.ndarray:
        found = self.tree.radius_neighbors(np.asarray(points, np.float64), return_distance=False)
        return np.array([len(f) for f in found], dtype=np.int64)

    def rows(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        graph = self.tree.radius_neighbors_graph(np.asarray(points, np.float64),
                                                 mode="connectivity")  # fmt: skip
        return graph.indptr.astype(np.int64), graph.indices.astype(np.int64)


class GridSearch:
    """Every node within ``radius`` of each query, through a grid of cells of just over half
    the queries' reach, the queries taken cell by cell (see :mod:`torchfuzzy._nnc_kernel`).

    Args:
        centers: ``(M, D)`` node centres.
        radius: the search radius ``R``.
        circles: pairs ``(sin, cos)`` of inputs that hold an angle's sine and cosine.
        dtype: the precision distances are measured in (float64, or float32 to decide as
            float32 arithmetic does; a query of a lower precision is converted exactly).

    Raises ValueError where the grid would have more than :data:`GRID_DIMS` dimensions.
    """

    #: cells per reach: a query cell's block spans ``2 · CELLS + 1`` cells per dimension
    #: (fewer, larger cells: fewer cells to visit, more nodes to measure)
    CELLS = 2

    def __init__(self, centers: np.ndarray, radius: float, circles=(), dtype=np.float64) -> None:
        import torchfuzzy._nnc_kernel as kernel

        self.kernel = kernel
        m, d = centers.shape
        pairs = check_circles(circles, d)
        paired = {i for pair in pairs for i in pair}
        self.sines = np.array([p[0] for p in pairs], dtype=np.int64)
        self.cosines = np.array([p[1] for p in pairs], dtype=np.int64)
        self.linear = np.array([i for i in range(d) if i not in paired], dtype=np.int64)
        dims = len(pairs) + len(self.linear)
        if dims > GRID_DIMS or m == 0:
            raise ValueError(f"no grid of {dims} dimensions (> {GRID_DIMS}) or of no nodes")
        self.radius = float(radius)
        exact = centers.astype(np.float64)  # the grid's geometry, in float64
        self.off_circle = off_circle(exact, self.sines, self.cosines)
        circle = len(pairs)
        # a side a hair under reach / CELLS: a block then spans CELLS cells each side
        sides = np.maximum(self._reach(self.off_circle, exact) / (self.CELLS - 1e-3), 1e-300)
        inputs = exact[:, self.linear]
        spans = np.concatenate([np.full(circle, 2 * math.pi), np.ptp(inputs, 0)])
        while True:
            cells = np.concatenate([
                np.maximum(1, np.floor(spans[:circle] / sides[:circle])),  # whole cells round
                np.floor(spans[circle:] / sides[circle:]) + 3,  # + the two open-ended ones
            ]).astype(np.int64)  # fmt: skip
            if float(np.prod(cells.astype(np.float64))) <= min(GRID_CELLS, max(4096, 8 * m)):
                break
            sides = sides * 2.0
        sides[:circle] = 2 * math.pi / cells[:circle]
        lows = np.concatenate([np.full(circle, -math.pi), inputs.min(0) - sides[circle:]])
        strides = np.ones(dims, dtype=np.int64)
        for g in range(dims - 2, -1, -1):
            strides[g] = strides[g + 1] * cells[g + 1]
        self.lows, self.sides, self.cells, self.strides = lows, sides, cells, strides
        keys = self._keys(centers)
        #: node indices in the grid's order: by cell key, then by index
        self.order = np.argsort(keys, kind="stable")
        #: each node's position in that order: the order a query's neighbours are listed in
        self.rank = np.empty(m, dtype=np.int64)
        self.rank[self.order] = np.arange(m)
        total = int(np.prod(cells))
        self.starts = np.zeros(total + 1, dtype=np.int64)
        np.cumsum(np.bincount(keys, minlength=total), out=self.starts[1:])
        #: the nodes' centres in that order, feature by feature ``(D, M)``
        self.points = np.ascontiguousarray(centers[self.order].T, dtype=dtype)
        #: the radius test, in that precision (as ``d² <= R²`` reads in it)
        self.r2 = self.points.dtype.type(self.radius**2)

    def _reach(self, off: float, points: np.ndarray) -> np.ndarray:
        """Each grid dimension's reach: ``R`` for an input, :func:`chord_reach` for an
        angle, widened a little (1e-6 of it: more than float32's rounding of a distance) so
        that rounding cannot leave a neighbour's cell out."""
        angle = chord_reach(self.radius, off)
        scale = float(np.abs(points[:, self.linear]).max()) if self.linear.size else 0.0
        circle, inputs = len(self.sines), len(self.linear)
        reach = np.concatenate([np.full(circle, angle), np.full(inputs, self.radius)])
        size = np.concatenate([np.full(circle, math.pi), np.full(inputs, scale)])
        return reach * (1 + 1e-6) + 1e-12 * (1.0 + size)

    def _parallel(self, n: int):
        from torchfuzzy._numba import threads, use_threads

        parallel = use_threads(threads() if n >= self.kernel.PARALLEL_ROWS else 1)
        return parallel, (4 * threads() if parallel else 1)  # a few blocks per thread

    def _keys(self, points: np.ndarray) -> np.ndarray:
        from torchfuzzy._numba import LOCK

        keys = np.empty(points.shape[0], dtype=np.int64)
        with LOCK:
            parallel, pieces = self._parallel(points.shape[0])
            bounds = np.linspace(0, len(keys), min(len(keys), pieces) + 1).astype(np.int64)
            self.kernel.GRID_KEYS[parallel](bounds, points, self.sines, self.cosines, self.linear,
                                            self.lows, self.sides, self.cells, self.strides,
                                            keys)  # fmt: skip
        return keys

    def _plan(self, points: np.ndarray) -> tuple:
        """What a pass over the queries ``points`` needs: the kernel's ``grid`` tuple (their
        reach), and the queries cell by cell — their order, where each cell's run of them
        starts, and the cells' keys."""
        off = max(self.off_circle, off_circle(points, self.sines, self.cosines))
        grid = (self.sines, self.cosines, self.linear, self.lows, self.sides, self.cells,
                self.strides, self.starts, self._reach(off, points),
                (1.0 - min(off, 0.5)) ** 2 * (1.0 - 1e-6))  # fmt: skip
        keys = self._keys(points)
        queries = np.argsort(keys, kind="stable")
        sorted_keys = keys[queries]
        group_starts = np.flatnonzero(np.diff(sorted_keys, prepend=-1, append=-2)).astype(np.int64)
        return grid, queries, group_starts, sorted_keys[group_starts[:-1]]

    def _call(self, points: np.ndarray, plan=None, indptr=None, values=None, square=None,
              shift=None, bias: float = 0.0, best: bool = False):  # fmt: skip
        """One pass of the kernel over the queries ``points`` (``plan``: their
        :meth:`_plan`, made here if not given): neighbour counts always; node indices into
        the CSR rows ``indptr``; the best logit with ``best``; the sum of eq 2.11 with
        ``values``.  ``square``, ``shift``, ``values``: per node, node order."""
        from torchfuzzy._numba import LOCK

        n = points.shape[0]
        grid, queries, group_starts, group_keys = plan or self._plan(points)
        per_node = lambda a: np.ascontiguousarray(a[self.order], np.float64)  # noqa: E731
        empty, none = np.zeros(0), np.zeros(0, dtype=np.int64)
        indptr = none if indptr is None else indptr
        square = empty if square is None else per_node(square)
        shift = empty if shift is None else per_node(shift)
        values = np.zeros((0, 1)) if values is None else per_node(values)
        counts = np.empty(n, dtype=np.int64)
        indices = np.empty(int(indptr[-1]) if len(indptr) else 0, dtype=np.int64)
        out = np.empty((n if len(values) else 0, values.shape[1]))
        kept = np.empty(n if len(values) else 0)
        top = np.empty(n if best else 0)
        winner = np.empty(n if best else 0, dtype=np.int64)
        with LOCK:
            parallel, pieces = self._parallel(n)
            # blocks of query cells holding about as many queries each
            cut = np.linspace(0, n, min(len(group_keys), pieces) + 1)
            bounds = np.unique(np.searchsorted(group_starts, cut)).astype(np.int64)
            bounds[0], bounds[-1] = 0, len(group_keys)
            self.kernel.GRID_ROWS[parallel](
                bounds, group_starts, group_keys, queries, points, grid, self.points,
                self.r2, self.order, counts, indptr, indices, square, shift, values,
                float(bias), out, kept, top, winner,
            )  # fmt: skip
        return {"counts": counts, "indices": indices, "out": out, "kept": kept, "best": top,
                "index": winner}  # fmt: skip

    def counts(self, points: np.ndarray) -> np.ndarray:
        """Each query's neighbour count ``(N,)``."""
        return self._call(points)["counts"]

    def rows(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CSR rows of each query's neighbours (node indices, in the grid's order)."""
        plan = self._plan(points)  # one for both passes: the counts, then the indices
        indptr = np.zeros(points.shape[0] + 1, dtype=np.int64)
        np.cumsum(self._call(points, plan)["counts"], out=indptr[1:])
        return indptr, self._call(points, plan, indptr)["indices"]

    def nearest(
        self, points: np.ndarray, square: np.ndarray | None = None,
        shift: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Each query's most activated neighbour: the largest ``−d² / square + shift``
        (default: the nearest, ``−d²``), ties to the lowest node index, as ``(N,)`` logits
        and node indices (``−inf`` and −1 where no node lies within the radius)."""
        m = self.points.shape[1]
        square = np.ones(m) if square is None else square
        shift = np.zeros(m) if shift is None else shift
        found = self._call(points, square=square, shift=shift, best=True)
        return found["best"], found["index"]

    def softmax(
        self, points: np.ndarray, square: np.ndarray, shift: np.ndarray, values: np.ndarray,
        bias: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Eq 2.11's local sum as :func:`~torchfuzzy._nnc_kernel.softmax_rows` computes it,
        over each query's neighbours as they are found: outputs ``(N, O)``, the neighbours'
        total activation ``(N,)`` and their count ``(N,)``.  ``square`` (σ²), ``shift`` and
        ``values`` are per node, in node order."""
        found = self._call(points, values=values, square=square, shift=shift, bias=bias)
        return found["out"], found["kept"], found["counts"]


def radius_search(
    centers: np.ndarray, radius: float, circles=(), dtype=np.float64
) -> GridSearch | BallTreeSearch:
    """The search for every point of ``centers`` ``(M, D)`` within ``radius`` of a query:
    a :class:`GridSearch` (measuring in ``dtype``) where the grid applies and numba is
    installed, else a :class:`BallTreeSearch` (float64)."""
    centers = np.ascontiguousarray(centers)
    try:
        import torchfuzzy._nnc_kernel  # noqa: F401  (numba)
    except Exception:  # numba missing or its kernels do not build: the tree is exact too
        return BallTreeSearch(centers, radius)
    try:
        return GridSearch(centers, radius, circles, dtype)
    except ValueError:  # too many dimensions for a grid
        check_circles(circles, centers.shape[1])
        return BallTreeSearch(centers, radius)
