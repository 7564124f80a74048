import math

import numpy as np
import pytest
import torch

from torchfuzzy import NNC
from torchfuzzy import _nnc_kernel as kernel
from torchfuzzy.neighbours import (
    GRID_DIMS,
    BallTreeSearch,
    GridSearch,
    check_circles,
    chord_reach,
    radius_search,
)

CIRCLES = ((0, 3), (1, 4), (2, 5))


def _angles(n, seed, spread=math.pi):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1) * spread


def _features(q, scale=1.0):
    return (torch.cat([q.sin(), q.cos()], -1) * scale).numpy()


def _queries(nodes_q, seed):
    """Search boxes around node states, states across the wrap at ±π, states off the unit
    circle (features scaled by 1.02) and states far from every node."""
    g = torch.Generator().manual_seed(seed)
    box = nodes_q[:150, None] + (torch.rand(150, 16, 3, generator=g, dtype=torch.float64) - 0.5)
    wrap = torch.full((64, 3), math.pi) - torch.rand(64, 3, generator=g, dtype=torch.float64) * 0.2
    wrap[::2] *= -1
    near = _features(torch.cat([box.reshape(-1, 3), wrap]))
    off = _features(nodes_q[:100], scale=1.02)
    far = np.full((20, 6), 3.0)
    return np.ascontiguousarray(np.concatenate([near, off, far]))


def _tree_rows_in_grid_order(tree, grid, x):
    indptr, indices = tree.rows(x)
    rows = np.split(indices, indptr[1:-1])
    ordered = [r[np.argsort(grid.rank[r])] for r in rows]
    return indptr, np.concatenate(ordered).astype(np.int64)


@pytest.mark.parametrize("circles", [CIRCLES, ()])
def test_grid_finds_the_ball_trees_neighbours_and_sums_them_to_the_bit(circles):
    q = _angles(3000, seed=0)
    centers = _features(q)
    x = _queries(q, seed=1)
    radius = 0.45
    grid, tree = GridSearch(centers, radius, circles), BallTreeSearch(centers, radius)
    indptr, indices = grid.rows(x)
    tree_indptr, tree_indices = _tree_rows_in_grid_order(tree, grid, x)
    assert np.array_equal(indptr, tree_indptr) and np.array_equal(indices, tree_indices)
    per_row = np.diff(indptr)
    assert per_row.max() >= 10 and (per_row == 0).sum() >= 20  # full rows and empty ones
    # the sum over them: the grid's pass is the CSR kernel's sum over the same rows
    g = torch.Generator().manual_seed(2)
    m = centers.shape[0]
    sigmas = torch.rand(m, generator=g, dtype=torch.float64) * 0.05 + 0.05
    shift = torch.rand(m, generator=g, dtype=torch.float64).log()
    values = torch.rand(m, 2, generator=g, dtype=torch.float64) * 100
    out, kept, counts = grid.softmax(x, sigmas.square().numpy(), shift.numpy(),
                                     values.numpy(), 0.01)  # fmt: skip
    ref_out, ref_kept = kernel.softmax_rows(
        torch.from_numpy(x), torch.from_numpy(centers), sigmas, shift, values, 0.01,
        tree_indptr, tree_indices,
    )  # fmt: skip
    assert np.array_equal(counts, per_row)
    assert torch.equal(torch.from_numpy(out), ref_out)
    assert torch.equal(torch.from_numpy(kept), ref_kept)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_grid_nearest_is_the_exact_nearest_within_the_radius(dtype):
    # a lattice: many exact ties, which go to the lowest index
    axis = np.linspace(-1, 1, 9)
    centers = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    centers = np.concatenate([centers, centers[::7]]).astype(dtype)  # duplicates too
    g = np.random.default_rng(0)
    x = np.concatenate([g.uniform(-1.2, 1.2, (500, 3)), centers[::3] + 0.125]).astype(dtype)
    radius = 0.2
    grid = GridSearch(centers, radius, dtype=dtype)
    best, index = grid.nearest(x)
    d2 = ((x[:, None, :] - centers[None]) ** 2).sum(-1, dtype=dtype)  # in the same dtype
    within = d2.min(1) <= dtype(radius**2)
    assert within.any() and (~within).any()
    assert np.array_equal(index[within], d2.argmin(1)[within])  # argmin: the first of ties
    assert np.array_equal(-best[within], d2.min(1)[within].astype(np.float64))
    assert (index[~within] == -1).all() and np.isneginf(best[~within]).all()


def test_chord_reach_bounds_the_angle_between_close_pairs():
    g = np.random.default_rng(1)
    a, b = g.uniform(-math.pi, math.pi, (2, 20000))
    r1, r2 = g.uniform(0.97, 1.03, (2, 20000))
    u = np.stack([r1 * np.sin(a), r1 * np.cos(a)], 1)
    v = np.stack([r2 * np.sin(b), r2 * np.cos(b)], 1)
    distance = np.linalg.norm(u - v, axis=1)
    apart = np.abs((a - b + math.pi) % (2 * math.pi) - math.pi)
    for radius in (0.1, 0.5, 1.5):
        close = distance <= radius
        assert close.any()
        assert apart[close].max() <= chord_reach(radius, 0.03)
    assert chord_reach(2.5, 0.0) == math.pi  # no bound: the whole circle


def test_circles_are_checked_and_a_wide_grid_falls_back_to_the_tree():
    with pytest.raises(ValueError, match="names input 6"):
        check_circles([(0, 6)], 6)
    with pytest.raises(ValueError, match="input 1 is in two circles"):
        check_circles([(0, 1), (1, 2)], 6)
    with pytest.raises(ValueError, match="pair of inputs"):
        check_circles([(0, 1, 2)], 6)
    with pytest.raises(ValueError, match="names input"):
        NNC(4, 1, radius=0.1, sigma=0.1, circles=[(0, 4)])
    centers = np.random.default_rng(0).uniform(size=(200, GRID_DIMS + 1))
    assert isinstance(radius_search(centers, 0.3), BallTreeSearch)
    assert isinstance(radius_search(centers[:, :GRID_DIMS], 0.3), GridSearch)


def test_nnc_with_circles_infers_as_without_and_keeps_them_in_its_rules():
    q = _angles(4000, seed=3)
    x = torch.from_numpy(_features(q))
    y = torch.rand(4000, 1, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    kw = {"radius": 0.1, "sigma": 0.1, "mode": "max", "bias": 0.01, "dtype": torch.float64}
    plain = NNC(6, 1, **kw).fit(x, y)
    ring = NNC(6, 1, circles=CIRCLES, **kw).fit(x, y)
    assert torch.equal(plain.centers, ring.centers) and torch.equal(plain.values, ring.values)
    probe = torch.from_numpy(_queries(q, seed=5))
    assert isinstance(ring._search(), GridSearch) and ring.n_nodes > 512
    # the same neighbours, added in another order: equal to rounding
    torch.testing.assert_close(ring(probe), plain(probe), rtol=1e-13, atol=1e-12)
    torch.testing.assert_close(ring(probe), ring.forward_dense(probe), rtol=0, atol=1e-6)
    assert torch.equal(ring.nearest(probe), ring.node_logits(probe).argmax(1))
    from torchfuzzy import from_rules_text

    assert from_rules_text(ring.rules_text()).circles == CIRCLES


def test_refit_values_equals_a_second_fit_and_refuses_what_it_cannot_keep_exact():
    q = _angles(5000, seed=6)
    x = torch.from_numpy(_features(q))
    g = torch.Generator().manual_seed(7)
    y, z = torch.rand(2, 5000, 1, generator=g, dtype=torch.float64)
    kw = {"radius": 0.2, "sigma": 0.2, "mode": "max", "dtype": torch.float64}
    nnc = NNC(6, 1, circles=CIRCLES, **kw).fit(x, y)
    assert nnc.assigned.shape == (5000,)
    again = NNC(6, 1, circles=CIRCLES, **kw).fit(x, z)
    nnc.refit_values(z)
    for name in ("centers", "values", "counts", "sigmas"):
        assert torch.equal(getattr(nnc, name), getattr(again, name)), name
    with pytest.raises(ValueError, match="one target per sample"):
        nnc.refit_values(z[:10])
    with pytest.raises(ValueError, match="mode 'max'"):
        NNC(6, 1, radius=0.2, sigma=0.2, dtype=torch.float64).fit(x, y).refit_values(z)
    nnc.add_nodes(x[:3], torch.zeros(3, 1, dtype=torch.float64))
    with pytest.raises(Exception, match="no fixed nodes"):
        nnc.refit_values(z)
    nnc.partial_fit(x[:100], y[:100])  # on top of nodes: no assignment of every sample
    assert nnc.assigned is None
