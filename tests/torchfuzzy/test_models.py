import math

import pytest
import torch

from torchfuzzy import MLP, RBF, GaussianFFN
from torchfuzzy.reference import ffn_reference, rbf_reference


def _wave(n=400, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 2, generator=g, dtype=dtype) * 2 - 1
    return x, (2 * x).sin().sum(1, keepdim=True)


def _train_mse(model, x, y, steps, lr):
    """Full-batch Adam on the mean squared error; returns the last loss."""
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        loss = torch.mean((model(x) - y) ** 2)
        loss.backward()
        opt.step()
    return loss.item()


def test_ffn_matches_rule_loop_reference():
    torch.manual_seed(0)
    ffn = GaussianFFN(3, 7, 2, dtype=torch.float64)
    with torch.no_grad():
        ffn.sigmas = torch.rand(7, 3, dtype=torch.float64) + 0.3
    x = torch.rand(50, 3, dtype=torch.float64) * 2 - 1
    expected = ffn_reference(x, ffn.centers, ffn.sigmas, ffn.consequents)
    torch.testing.assert_close(ffn(x), expected)


def test_ffn_sigmas_stay_positive_and_setter_inverts():
    ffn = GaussianFFN(2, 3, 1)
    target = torch.tensor([[1e-4, 0.5], [2.0, 30.0], [1.0, 1.0]])
    ffn.sigmas = target
    torch.testing.assert_close(ffn.sigmas, target, rtol=1e-4, atol=1e-6)
    with torch.no_grad():
        ffn.raw_sigmas.fill_(-80.0)  # any raw value still gives a positive width
    assert (ffn.sigmas > 0).all()
    with pytest.raises(ValueError, match="sigmas must be finite and > 0"):
        ffn.sigmas = torch.zeros(3, 2)


def test_ffn_far_input_gives_no_nan():
    ffn = GaussianFFN(2, 4, 1)
    with torch.no_grad():
        ffn.centers.copy_(torch.tensor([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0], [2.0, 3.0]]))
        ffn.sigmas = torch.ones(4, 2)
        ffn.consequents.copy_(torch.tensor([[1.0], [2.0], [3.0], [4.0]]))
    out = ffn(torch.full((1, 2), 1e4))
    # every Gaussian underflows, yet the output is the nearest rule's consequent, not 0/0
    torch.testing.assert_close(out, torch.tensor([[3.0]]))


@pytest.mark.parametrize("method", ["kmeans", "fcm", "subtractive", "samples"])
def test_ffn_initialize_then_backprop_learns(method):
    x, y = _wave()
    ffn = GaussianFFN(2, 12, 1, dtype=torch.float64)
    ffn.initialize(x, y, method=method, generator=torch.Generator().manual_seed(0))
    start = torch.mean((ffn(x) - y) ** 2).item()
    assert start < torch.var(y).item()  # least-squares consequents beat the mean
    loss = _train_mse(ffn, x, y, steps=150, lr=0.02)
    assert loss < 0.5 * start and loss < 0.01


def test_rbf_fit_uses_eq_2_8_widths_and_least_squares():
    # two tight, far blobs: k-means finds them, eq 2.8 gives their RMS radius
    g = torch.Generator().manual_seed(0)
    a = torch.randn(100, 2, generator=g, dtype=torch.float64) * 0.1
    b = torch.randn(100, 2, generator=g, dtype=torch.float64) * 0.1 + 5
    x = torch.cat([a, b])
    y = torch.cat([torch.ones(100, 1), -torch.ones(100, 1)]).double()
    rbf = RBF(2, 2, 1, dtype=torch.float64).fit(x, y, generator=torch.Generator().manual_seed(0))
    order = rbf.centers[:, 0].argsort()
    for blob, k in zip((a, b), order):
        center = blob.mean(0)
        torch.testing.assert_close(rbf.centers[k], center)
        rms = (blob - center).square().sum(1).mean().sqrt()
        torch.testing.assert_close(rbf.widths[k], rms)
    design = torch.cat([rbf.hidden(x), torch.ones(200, 1, dtype=torch.float64)], 1)
    best = torch.linalg.lstsq(design, y).solution
    torch.testing.assert_close(
        torch.cat([rbf.weight.T, rbf.bias[None]]), best, rtol=1e-6, atol=1e-8
    )


def test_rbf_matches_unit_loop_and_fits_a_smooth_function():
    x, y = _wave(600)
    rbf = RBF(2, 30, 1, dtype=torch.float64).fit(
        x, y, width_scale=3.0, generator=torch.Generator().manual_seed(0)
    )
    expected = rbf_reference(x, rbf.centers, rbf.widths, rbf.weight, rbf.bias)
    torch.testing.assert_close(rbf(x), expected)
    assert (rbf(x) - y).abs().mean() < 0.02
    # still trainable end to end
    before = torch.mean((rbf(x) - y) ** 2).item()
    assert _train_mse(rbf, x, y, steps=50, lr=1e-3) < before


def test_mlp_sigmoid_is_eq_2_5_and_output_range_is_respected():
    net = MLP(
        2,
        (),
        1,
        slope=2.0,
        threshold=0.5,
        output="sigmoid",
        output_range=(-math.pi / 100, math.pi / 100),
        dtype=torch.float64,
    )
    with torch.no_grad():
        net.layers[0].weight.copy_(torch.tensor([[1.0, -1.0]]))
        net.layers[0].bias.zero_()
    x = torch.tensor([[0.3, 0.1]], dtype=torch.float64)
    s = 1 / (1 + math.exp(0.5 - 2.0 * 0.2))
    assert net(x).item() == pytest.approx(-math.pi / 100 + 2 * math.pi / 100 * s, rel=1e-6)
    big = net(torch.randn(100, 2, dtype=torch.float64) * 100)
    assert (big.abs() <= math.pi / 100 + 1e-7).all()


def test_mlp_learns_xor():
    torch.manual_seed(0)
    x = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
    y = torch.tensor([[0.0], [1.0], [1.0], [0.0]])
    net = MLP(2, (4,), 1, slope=2.0)
    assert _train_mse(net, x, y, steps=800, lr=0.05) < 0.01


def test_model_argument_errors():
    with pytest.raises(ValueError, match="n_rules must be >= 1, got 0"):
        GaussianFFN(2, 0, 1)
    with pytest.raises(TypeError, match="in_features must be an int, got float"):
        RBF(2.0, 3, 1)
    with pytest.raises(ValueError, match="unknown output activation 'tanh'"):
        MLP(2, (3,), 1, output="tanh")
    with pytest.raises(ValueError, match="output_range must be"):
        MLP(2, (3,), 1, output="sigmoid", output_range=(1.0, -1.0))
    with pytest.raises(ValueError, match="unknown initialisation method 'grid'"):
        GaussianFFN(2, 3, 1).initialize(torch.zeros(10, 2), method="grid")
    with pytest.raises(ValueError, match="at least n_centers=5 samples, got 3"):
        RBF(2, 5, 1).fit(torch.rand(3, 2), torch.rand(3, 1))
    with pytest.raises(ValueError, match="y contains NaN or Inf"):
        RBF(2, 2, 1).fit(torch.rand(4, 2), torch.tensor([[0.0], [float("inf")], [1.0], [2.0]]))
    with pytest.raises(ValueError, match=r"last dimension 2 \(in_features\), got shape \(4, 3\)"):
        MLP(2, (3,), 1)(torch.zeros(4, 3))
    with pytest.raises(TypeError, match="x must be a torch.Tensor, got list"):
        GaussianFFN(2, 3, 1)([[0.0, 0.0]])


@pytest.mark.parametrize("activation, fn", [("tanh", torch.tanh), ("relu", torch.relu)])
def test_mlp_hidden_activations_compute_by_hand(activation, fn):
    net = MLP(3, (5, 4), 2, activation=activation, dtype=torch.float64)
    x = torch.randn(7, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    a, b, c = net.layers
    expected = c(fn(b(fn(a(x)))))
    torch.testing.assert_close(net(x), expected)
    with pytest.raises(ValueError, match="hidden activation"):
        MLP(3, (5,), 2, activation="gelu")
