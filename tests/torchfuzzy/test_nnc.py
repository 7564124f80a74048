import pytest
import torch

from torchfuzzy import NNC, NNC_MODES, NotFittedError
from torchfuzzy import nnc as nnc_module
from torchfuzzy.reference import nnc_fit_reference, nnc_predict_reference


def _data(n, d=3, o=2, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, d, generator=g, dtype=dtype) * 2 - 1
    y = torch.randn(n, o, generator=g, dtype=dtype)
    return x, y


@pytest.mark.parametrize("mode", list(NNC_MODES))
@pytest.mark.parametrize("chunk_size", [1, 37, 4096])
def test_fit_matches_per_sample_reference(mode, chunk_size):
    x, y = _data(1500, seed=1)
    nnc = NNC(
        3,
        2,
        radius=0.35,
        sigma=0.4,
        mode=mode,
        bias=0.05,
        chunk_size=chunk_size,
        dtype=torch.float64,
    ).fit(x, y)
    centers, values, counts = nnc_fit_reference(x, y, 0.35, mode)
    assert nnc.n_nodes == centers.shape[0] > 50
    torch.testing.assert_close(nnc.centers, centers, rtol=0, atol=0)
    torch.testing.assert_close(nnc.counts, counts, rtol=0, atol=0)
    torch.testing.assert_close(nnc.values, values, rtol=1e-6, atol=1e-6)
    xt, _ = _data(64, seed=2)
    expected = nnc_predict_reference(xt, centers, values, counts, nnc.sigmas, mode, 0.05)
    torch.testing.assert_close(nnc(xt), expected, rtol=1e-6, atol=1e-6)


def test_partial_fit_continues_in_order_and_skips_fixed_nodes():
    x, y = _data(900, seed=4)
    nnc = NNC(3, 2, radius=0.3, sigma=0.3, dtype=torch.float64)
    nnc.partial_fit(x[:300], y[:300])
    nnc.add_nodes(x[300:310] + 0.01, torch.zeros(10, 2, dtype=torch.float64), sigma=0.1)
    nnc.partial_fit(x[300:], y[300:])
    c0, v0, n0 = nnc_fit_reference(x[:300], y[:300], 0.3)
    # continue the reference from the same state, fixed nodes included but not learning
    centers = list(c0) + list(x[300:310] + 0.01)
    sums = list(v0 * n0[:, None]) + [torch.zeros(2, dtype=torch.float64)] * 10
    counts = n0.tolist() + [1.0] * 10
    learning = [True] * len(c0) + [False] * 10
    centers, values, counts = nnc_fit_reference(
        x[300:], y[300:], 0.3, "mean", centers, sums, counts, learning
    )
    torch.testing.assert_close(nnc.centers, centers, rtol=0, atol=0)
    torch.testing.assert_close(nnc.counts, counts, rtol=0, atol=0)
    torch.testing.assert_close(nnc.values, values, rtol=1e-9, atol=1e-9)
    assert nnc.fixed.sum() == 10
    assert (nnc.values[nnc.fixed] == 0).all()
    assert torch.allclose(nnc.sigmas[nnc.fixed], torch.tensor(0.1, dtype=torch.float64))


def test_order_dependence_is_the_thesis_rule():
    # 0 makes a node; 0.6 is farther than the radius, so it makes another; 0.35 joins the
    # nearer one (0.6).  In the order 0, 0.35, 0.6 the sample 0.35 joins node 0 instead.
    x = torch.tensor([[0.0], [0.6], [0.35]])
    y = torch.tensor([[1.0], [3.0], [5.0]])
    nnc = NNC(1, 1, radius=0.5, sigma=0.3).fit(x, y)
    assert nnc.centers.flatten().tolist() == pytest.approx([0.0, 0.6])
    assert nnc.values.flatten().tolist() == pytest.approx([1.0, 4.0])
    assert nnc.counts.tolist() == [1.0, 2.0]
    swapped = NNC(1, 1, radius=0.5, sigma=0.3).fit(x[[0, 2, 1]], y[[0, 2, 1]])
    assert swapped.centers.flatten().tolist() == pytest.approx([0.0, 0.6])
    assert swapped.values.flatten().tolist() == pytest.approx([3.0, 3.0])
    assert swapped.counts.tolist() == [2.0, 1.0]


def test_modes_differ_as_described():
    x = torch.tensor([[0.0], [0.1], [0.2]])
    y = torch.tensor([[2.0], [8.0], [5.0]])
    got = {m: NNC(1, 1, radius=1.0, sigma=1.0, mode=m).fit(x, y).values.item() for m in NNC_MODES}
    assert got == pytest.approx({"mean": 5.0, "first": 2.0, "wta": 5.0, "max": 8.0})


def test_biased_activation_falls_to_zero_far_away_and_never_nans():
    x, y = _data(300, seed=5)
    y = y.abs() + 1
    plain = NNC(3, 2, radius=0.3, sigma=0.2).fit(x.float(), y.float())
    biased = NNC(3, 2, radius=0.3, sigma=0.2, bias=0.01).fit(x.float(), y.float())
    far = torch.full((2, 3), 50.0)
    # far from every node, the plain output is the value of the nearest node (the softmax
    # over node activations puts all weight on it)
    nearest = plain.values[plain.nearest(far)]
    torch.testing.assert_close(plain(far), nearest)
    assert bool((nearest > 1).all())
    torch.testing.assert_close(biased(far), torch.zeros(2, 2))
    far.requires_grad_(True)
    biased(far).sum().backward()
    assert torch.isfinite(far.grad).all()


def test_wta_uses_the_winner_only():
    x = torch.tensor([[0.0], [1.0]])
    y = torch.tensor([[0.0], [10.0]])
    nnc = NNC(1, 1, radius=0.5, sigma=2.0, mode="wta").fit(x, y)
    assert nnc(torch.tensor([[0.4]])).item() == 0.0
    assert nnc(torch.tensor([[0.6]])).item() == 10.0


def test_gradient_is_finite_at_a_node_centre():
    x, y = _data(50, seed=6)
    nnc = NNC(3, 2, radius=0.3, sigma=0.3, dtype=torch.float64).fit(x, y)
    at = nnc.centers[:3].clone().requires_grad_(True)
    nnc(at).sum().backward()
    assert torch.isfinite(at.grad).all()


def test_large_inference_is_chunked_and_equal():
    x, y = _data(3000, seed=7, dtype=torch.float32)
    nnc = NNC(3, 2, radius=0.2, sigma=0.3, cutoff=None).fit(x, y)  # dense, in chunks
    probe = torch.rand(40000, 3) * 2 - 1
    full = nnc(probe)
    rows = (1 << 24) // nnc.n_nodes  # the chunk forward_flat uses
    assert probe.shape[0] > rows  # several chunks, the last one partial
    pieces = torch.cat([nnc(part) for part in probe.split(1000)])  # one small call each
    torch.testing.assert_close(full, pieces)  # the whole output, the last chunk included


def test_errors():
    nnc = NNC(3, 1, radius=0.3, sigma=0.3)
    with pytest.raises(NotFittedError, match="no nodes yet"):
        nnc(torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"last dimension 3 \(in_features\), got shape \(5, 4\)"):
        nnc.fit(torch.zeros(5, 4), torch.zeros(5, 1))
    with pytest.raises(ValueError, match="y must have leading shape"):
        nnc.fit(torch.zeros(5, 3), torch.zeros(4, 1))
    with pytest.raises(ValueError, match="x contains NaN or Inf"):
        nnc.fit(torch.tensor([[0.0, float("nan"), 0.0]]), torch.zeros(1, 1))
    with pytest.raises(TypeError, match="floating-point"):
        nnc.fit(torch.zeros(5, 3, dtype=torch.long), torch.zeros(5, 1))
    with pytest.raises(TypeError, match="dtype torch.float64 but the module is torch.float32"):
        nnc.fit(torch.zeros(5, 3, dtype=torch.float64), torch.zeros(5, 1, dtype=torch.float64))
    with pytest.raises(ValueError, match="unknown NNC mode 'avg'; valid: 'mean', 'first'"):
        NNC(3, 1, radius=0.3, sigma=0.3, mode="avg")
    with pytest.raises(ValueError, match="radius must be finite and > 0"):
        NNC(3, 1, radius=0.0, sigma=0.3)
    with pytest.raises(ValueError, match="sigma must be finite and > 0"):
        nnc.fit(torch.zeros(5, 3), torch.zeros(5, 1)).add_nodes(
            torch.zeros(1, 3), torch.zeros(1, 1), sigma=-1
        )


@pytest.mark.parametrize("mode", ["mean", "max"])
def test_lattice_data_with_exact_ties_matches_reference(mode):
    # samples on a lattice put many of them at bit-identical distances from two nodes
    g = torch.Generator().manual_seed(8)
    x = torch.randint(-8, 9, (2000, 3), generator=g).double() * 0.25
    y = torch.randn(2000, 1, generator=g, dtype=torch.float64)
    nnc = NNC(3, 1, radius=0.5, sigma=0.5, mode=mode, dtype=torch.float64).fit(x, y)
    centers, values, counts = nnc_fit_reference(x, y, 0.5, mode)
    torch.testing.assert_close(nnc.centers, centers, rtol=0, atol=0)
    torch.testing.assert_close(nnc.counts, counts, rtol=0, atol=0)
    torch.testing.assert_close(nnc.values, values, rtol=1e-9, atol=1e-9)


def test_many_dimensions_use_the_matrix_product_path_exactly():
    x, y = _data(800, d=8, o=1, seed=9)
    nnc = NNC(8, 1, radius=1.2, sigma=1.0, dtype=torch.float64).fit(x, y)
    centers, values, counts = nnc_fit_reference(x, y, 1.2)
    assert nnc.n_nodes == centers.shape[0] > 20
    torch.testing.assert_close(nnc.centers, centers, rtol=0, atol=0)
    torch.testing.assert_close(nnc.counts, counts, rtol=0, atol=0)
    torch.testing.assert_close(nnc.values, values, rtol=1e-9, atol=1e-9)


def test_per_sample_baseline_agrees_with_reference():
    from torchfuzzy.reference import nnc_fit_per_sample

    x, y = _data(600, seed=10)
    for mode in NNC_MODES:
        fast = nnc_fit_per_sample(x, y, 0.3, mode)
        slow = nnc_fit_reference(x, y, 0.3, mode)
        for a, b in zip(fast, slow):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_nearest_picks_the_most_activated_node():
    nnc = NNC(1, 1, radius=0.5, sigma=1.0).fit(
        torch.tensor([[0.0], [1.0], [3.0]]), torch.tensor([[1.0], [2.0], [3.0]])
    )
    x = torch.tensor([[-5.0], [0.4], [0.6], [1.9], [2.1], [9.0]])
    assert nnc.nearest(x).tolist() == [0, 0, 1, 1, 2, 2]
    assert nnc.nearest(torch.zeros(2, 4, 1)).shape == (2, 4)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_blocks_of_rows_change_no_result(monkeypatch, dtype):
    # nearest and the dense sum work through blocks of rows that fit the cache.  The
    # distances' cross term is a matrix product, and BLAS may pick another kernel for a
    # block of 7 rows than for 5000 (MKL does on AMD EPYC: the last bits differ, in float32
    # and float64), so the guarantee is the nearest node exactly and the sum to rounding
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3000, 4, generator=g, dtype=dtype)
    nnc = NNC(4, 1, radius=0.05, sigma=0.1, dtype=dtype).fit(x, x.sum(1, keepdim=True))
    queries = torch.rand(5000, 4, generator=g, dtype=dtype)
    monkeypatch.setattr(NNC, "BLOCK_ENTRIES", 1 << 40)  # one block
    assert len(nnc._blocks(queries)) == 1
    whole = nnc.nearest(queries), nnc.forward_dense(queries)
    monkeypatch.setattr(NNC, "BLOCK_ENTRIES", 7 * nnc.n_nodes)  # blocks of 7 rows
    assert len(nnc._blocks(queries)) == 715
    assert torch.equal(nnc.nearest(queries), whole[0])
    torch.testing.assert_close(nnc.forward_dense(queries), whole[1])
    assert nnc.nearest(queries[:0]).shape == (0,)


def test_state_dict_loads_into_an_unfitted_nnc_and_reproduces_outputs():
    x, y = _data(400, seed=9)
    kw = dict(radius=0.3, sigma=0.25, mode="max", bias=0.05, dtype=torch.float64)
    fitted = NNC(3, 2, **kw).fit(x, y)
    empty = NNC(3, 2, **kw)
    with pytest.raises(NotFittedError):
        empty(x[:3])
    empty.load_state_dict(fitted.state_dict())
    assert empty.n_nodes == fitted.n_nodes
    probe = torch.rand(50, 3, dtype=x.dtype) * 2 - 1
    torch.testing.assert_close(empty(probe), fitted(probe), rtol=0, atol=0)


@pytest.mark.parametrize("mode", list(NNC_MODES))
@pytest.mark.parametrize("bias", [0.0, 0.05])
def test_local_inference_stays_within_its_bound_of_the_dense_sum(mode, bias, monkeypatch):
    # a value function on a 3-torus as (sin, cos) features, with wall nodes of another σ;
    # queries near the data (a search box around states) and far from it
    g = torch.Generator().manual_seed(5)
    q = (torch.rand(1500, 3, generator=g, dtype=torch.float64) * 2 - 1) * 3.1416
    feats = lambda q: torch.cat([q.sin(), q.cos()], -1)  # noqa: E731
    y = torch.rand(1500, 1, generator=g, dtype=torch.float64) * 100
    nnc = NNC(6, 1, radius=0.15, sigma=0.12, mode=mode, bias=bias, dtype=torch.float64)
    nnc.fit(feats(q), y)
    walls = (torch.rand(50, 3, generator=g, dtype=torch.float64) * 2 - 1) * 3.1416
    nnc.add_nodes(feats(walls), torch.zeros(50, 1, dtype=torch.float64), sigma=0.06)
    near = q[:200, None] + (torch.rand(200, 8, 3, generator=g, dtype=torch.float64) - 0.5)
    far = torch.full((64, 6), 3.0, dtype=torch.float64)  # beyond every node
    x = torch.cat([feats(near.reshape(-1, 3)), far])
    dense_rows = []
    dense = NNC.forward_dense

    def spy(self, rows):
        dense_rows.append(rows.shape[0])
        return dense(self, rows)

    monkeypatch.setattr(NNC, "forward_dense", spy)
    local = nnc(x)
    assert sum(dense_rows) < x.shape[0] // 4  # the local sum did most of the work
    exact = dense(nnc, x)
    bound = NNC.LOCAL_TOLERANCE * float(nnc.values.abs().max())
    assert float((local - exact).abs().max()) <= bound
    if mode == "wta":  # the same winner: equal to rounding
        torch.testing.assert_close(local, exact, rtol=1e-12, atol=1e-12)
    else:  # the compiled local sum is the torch one (kept for autograd and other devices)
        monkeypatch.setattr(nnc_module, "_KERNEL", False)
        torch.testing.assert_close(nnc(x), local, rtol=1e-12, atol=1e-12)
        single = nnc.to(torch.float32)
        monkeypatch.setattr(nnc_module, "_KERNEL", None)
        compiled = single(x.float())
        monkeypatch.setattr(nnc_module, "_KERNEL", False)
        torch.testing.assert_close(compiled, single(x.float()), rtol=1e-6, atol=1e-4)


def test_local_inference_keeps_the_gradient_and_can_be_turned_off():
    x, y = _data(3000, d=3, o=1)
    nnc = NNC(3, 1, radius=0.1, sigma=0.1, dtype=torch.float64).fit(x, y)
    assert nnc.n_nodes > 512
    probe = x[:200].clone().requires_grad_(True)
    nnc(probe).sum().backward()
    local_grad = probe.grad.clone()
    probe.grad = None
    nnc.forward_dense(probe).sum().backward()
    torch.testing.assert_close(local_grad, probe.grad, rtol=1e-6, atol=1e-6)
    off = NNC(3, 1, radius=0.1, sigma=0.1, cutoff=None, dtype=torch.float64).fit(x, y)
    torch.testing.assert_close(off(x[:500]), nnc.forward_dense(x[:500]), rtol=0, atol=0)


def test_grid_nearest_with_birth_times_equals_the_masked_brute_force():
    from torchfuzzy.nnc import nearest_within_grid

    g = torch.Generator().manual_seed(0)
    x = torch.rand(400, 3, generator=g, dtype=torch.float64)
    centers = torch.rand(60, 3, generator=g, dtype=torch.float64)
    born = torch.randint(0, 400, (60,), generator=g)
    now = torch.arange(400)
    radius = 0.2
    best, index = nearest_within_grid(x, centers, radius, born=born, now=now)
    d2 = (x[:, None] - centers).square().sum(-1).masked_fill(born[None] >= now[:, None], torch.inf)
    expected, expected_index = d2.min(1)
    within = expected <= radius**2
    assert within.any() and (~within).any()
    torch.testing.assert_close(best[within], expected[within])
    assert torch.equal(index[within], expected_index[within])
    assert bool((best[~within] > radius**2).all())  # nothing valid within the radius


@pytest.mark.parametrize("mode", ["max", "mean"])
def test_forward_columns_reads_each_querys_own_column_of_other_values(mode):
    """Query i with column c_i gets what an NNC holding ``values`` as its own values outputs
    in column c_i — locally summed (many nodes and queries) and densely (few)."""
    g = torch.Generator().manual_seed(3)
    x = torch.rand(3000, 3, generator=g, dtype=torch.float64)
    nnc = NNC(3, 1, radius=0.05, sigma=0.05, mode=mode, bias=0.01).double()
    nnc.fit(x, x[:, :1])
    values = torch.rand(nnc.n_nodes, 5, generator=g, dtype=torch.float64) * 100
    other = NNC(3, 5, radius=0.05, sigma=0.05, mode=mode, bias=0.01).double()
    other.load_state_dict({**nnc.state_dict(), "values": values})
    for queries in (torch.rand(800, 3, generator=g, dtype=torch.float64) * 1.4 - 0.2, x[:10]):
        column = torch.randint(5, (queries.shape[0],), generator=g)
        expected = other(queries)[torch.arange(queries.shape[0]), column]
        got = nnc.forward_columns(queries, values, column)
        assert torch.allclose(got, expected, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="values must have shape"):
        nnc.forward_columns(x[:4], values[:-1], torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match="column indices"):
        nnc.forward_columns(x[:4], values, torch.full((4,), 5))
