import pytest
import torch

from torchfuzzy._distances import squared_distances_to


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-10), (torch.float32, 1e-3)])
@pytest.mark.parametrize("scale_shape", [None, (7,), (7, 3)])
def test_expanded_distances_equal_the_broadcast_differences_far_from_the_origin(
    dtype, tol, scale_shape
):
    g = torch.Generator().manual_seed(0)
    offset = 1000.0  # data far from the origin: the expansion is shifted, so no cancellation
    x = (torch.randn(50, 3, generator=g) + offset).to(dtype)
    c = (torch.randn(7, 3, generator=g) + offset).to(dtype)
    scale = None if scale_shape is None else (torch.rand(scale_shape, generator=g) + 0.5)
    s = 1.0 if scale is None else (scale[:, None] if scale.dim() == 1 else scale).to(dtype)
    expected = ((x[:, None, :] - c) / s).square().sum(-1)
    got = squared_distances_to(x, c, None if scale is None else scale.to(dtype))
    torch.testing.assert_close(got, expected, rtol=tol, atol=tol)
    assert bool((squared_distances_to(c, c) >= 0).all())


def test_expanded_distances_have_the_gradients_of_the_differences():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(5, 2, generator=g, dtype=torch.float64, requires_grad=True)
    c = torch.randn(4, 2, generator=g, dtype=torch.float64, requires_grad=True)
    s = (torch.rand(4, 2, generator=g, dtype=torch.float64) + 0.5).requires_grad_()
    got = torch.autograd.grad(squared_distances_to(x, c, s).sum(), (x, c, s))
    expected = torch.autograd.grad(((x[:, None] - c) / s).square().sum(), (x, c, s))
    for a, b in zip(got, expected):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("scale", [None, "per-centre", "per-dimension"])
def test_an_empty_batch_of_inputs_gives_an_empty_result(scale):
    centers = torch.rand(5, 3, dtype=torch.float64)
    s = {None: None, "per-centre": torch.ones(5, dtype=torch.float64),
         "per-dimension": torch.ones(5, 3, dtype=torch.float64)}[scale]  # fmt: skip
    out = squared_distances_to(torch.zeros(0, 3, dtype=torch.float64), centers, s)
    assert out.shape == (0, 5)


def test_inference_in_place_gives_the_numbers_of_the_graph():
    """Under no_grad the distances, an RBF's hidden layer and a GaussianFFN's softmax work in
    place: bit for bit what the differentiable path gives, and the inputs left untouched."""
    from torchfuzzy import RBF, GaussianFFN

    g = torch.Generator().manual_seed(0)
    x = torch.randn(3000, 6, generator=g)
    y = x.sum(1, keepdim=True)
    models = [
        RBF(6, 40, 1).fit(x, y, generator=torch.Generator().manual_seed(1)),
        GaussianFFN(6, 30, 1).initialize(x, y, generator=torch.Generator().manual_seed(1)),
    ]
    for model in models:
        traced = model(x)
        with torch.no_grad():
            assert torch.equal(model(x), traced.detach())
    centers, scale = torch.randn(9, 6, generator=g), torch.rand(9, 6, generator=g) + 0.5
    before = x.clone()
    with torch.no_grad():
        quiet = squared_distances_to(x, centers, scale)
    assert torch.equal(quiet, squared_distances_to(x, centers, scale)) and torch.equal(x, before)
