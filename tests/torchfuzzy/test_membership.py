import math

import pytest
import torch

from torchfuzzy import membership as mf


def test_values_at_known_points():
    x = torch.tensor([-1.0, 0.0, 0.5, 1.0, 2.0])
    torch.testing.assert_close(
        mf.gaussian(x, torch.tensor(0.0), torch.tensor(1.0)), torch.exp(-0.5 * x**2)
    )
    torch.testing.assert_close(
        mf.bell(x, torch.tensor(1.0), torch.tensor(2.0), torch.tensor(0.0)),
        torch.tensor([0.5, 1.0, 1 / (1 + 0.5**4), 0.5, 1 / 17]),
    )
    torch.testing.assert_close(
        mf.triangular(x, torch.tensor(-1.0), torch.tensor(0.0), torch.tensor(1.0)),
        torch.tensor([0.0, 1.0, 0.5, 0.0, 0.0]),
    )
    torch.testing.assert_close(
        mf.trapezoidal(
            x, torch.tensor(-1.0), torch.tensor(0.0), torch.tensor(0.5), torch.tensor(1.5)
        ),
        torch.tensor([0.0, 1.0, 1.0, 0.5, 0.0]),
    )
    # eq 2.5: 1 / (1 + exp(α - x)) is slope 1, threshold α
    torch.testing.assert_close(
        mf.sigmoid(x, torch.tensor(1.0), torch.tensor(0.5)), 1 / (1 + torch.exp(0.5 - x))
    )


def test_degenerate_shoulders_are_vertical_edges_without_nan():
    x = torch.tensor([-0.5, 0.0, 0.5], requires_grad=True)
    y = mf.triangular(x, torch.tensor(0.0), torch.tensor(0.0), torch.tensor(1.0))
    torch.testing.assert_close(y.detach(), torch.tensor([0.0, 1.0, 0.5]))
    y.sum().backward()
    assert torch.isfinite(x.grad).all()


def test_bell_gradient_is_finite_at_its_centre():
    x = torch.zeros(3, requires_grad=True)
    mf.bell(x, torch.tensor(0.5), torch.tensor(0.75), torch.tensor(0.0)).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_broadcast_over_batch_inputs_and_terms():
    x = torch.rand(8, 3, 1)  # (B, D, 1) against (D, T) terms
    c = torch.rand(3, 4)
    out = mf.get_membership("gaussian")(x, c, torch.ones(3, 4))
    assert out.shape == (8, 3, 4)


def test_norms():
    mu = torch.tensor([[0.2, 0.5, 0.9]])
    assert mf.get_t_norm("product")(mu).item() == pytest.approx(0.09)
    assert mf.get_t_norm("min")(mu).item() == pytest.approx(0.2)
    assert mf.get_s_norm("max")(mu).item() == pytest.approx(0.9)
    assert mf.get_s_norm("probor")(mu).item() == pytest.approx(1 - 0.8 * 0.5 * 0.1)
    assert mf.complement(mu)[0].tolist() == pytest.approx([0.8, 0.5, 0.1])


def test_registry_errors_list_valid_names():
    with pytest.raises(
        ValueError, match="unknown membership function 'cauchy'; valid: 'gaussian', 'bell'"
    ):
        mf.get_membership("cauchy")
    with pytest.raises(ValueError, match="unknown T-norm 'lukasiewicz'; valid: 'product', 'min'"):
        mf.get_t_norm("lukasiewicz")
    assert math.isclose(float(mf.MEMBERSHIPS["bell"](torch.tensor(0.0), 1.0, 2.0, 0.0)), 1.0)
