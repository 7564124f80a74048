import math

import pytest
import torch

from torchfuzzy import membership as mf
from torchfuzzy.reference import MEMBERSHIP_PARAMS, membership_reference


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


# (a, b, c, d), then x → value, computed by hand at and around every breakpoint
TRAPEZOIDS = {
    # asymmetric, no vertical side
    (0.0, 1.0, 1.5, 3.5): {
        -0.1: 0,
        0: 0,
        0.25: 0.25,
        1: 1,
        1.2: 1,
        1.5: 1,
        2.0: 0.75,
        3.5: 0,
        3.6: 0,
    },
    # vertical right side (the case): closed at the shoulder, 0 beyond
    (0.0, 0.5, 1.0, 1.0): {-0.1: 0, 0: 0, 0.25: 0.5, 0.5: 1, 0.75: 1, 1.0: 1, 1.0001: 0, 1.5: 0},
    # vertical left side
    (2.0, 2.0, 3.0, 5.0): {1.9999: 0, 2.0: 1, 2.5: 1, 3.0: 1, 4.5: 0.25, 5.0: 0, 6.0: 0},
    # both sides vertical: a crisp interval, closed at both ends
    (-1.0, -1.0, 1.0, 1.0): {-1.0001: 0, -1.0: 1, 0.0: 1, 1.0: 1, 1.0001: 0},
}
TRIANGLES = {
    (0.0, 1.0, 4.0): {-1: 0, 0: 0, 0.5: 0.5, 1: 1, 2.5: 0.5, 4: 0, 4.5: 0},
    (0.0, 2.0, 2.0): {0: 0, 1: 0.5, 1.5: 0.75, 2: 1, 2.0001: 0, 3: 0},  # vertical right
    (1.0, 1.0, 3.0): {0.9999: 0, 1: 1, 2: 0.5, 3: 0, 3.5: 0},  # vertical left
    (2.0, 2.0, 2.0): {1.9999: 0, 2.0: 1, 2.0001: 0},  # a spike
}


BY_HAND = [("trapezoidal", p, v) for p, v in TRAPEZOIDS.items()]
BY_HAND += [("triangular", p, v) for p, v in TRIANGLES.items()]


@pytest.mark.parametrize("kind, params, points", BY_HAND)
def test_triangles_and_trapezoids_by_hand(kind, params, points):
    x = torch.tensor(list(points), dtype=torch.float64)
    expected = torch.tensor(list(points.values()), dtype=torch.float64)
    args = [torch.tensor(v, dtype=torch.float64) for v in params]
    torch.testing.assert_close(mf.MEMBERSHIPS[kind](x, *args), expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(membership_reference(kind, x, *args), expected, atol=1e-12, rtol=0)


@pytest.mark.parametrize("kind", ["gaussian", "bell", "sigmoid", "triangular", "trapezoidal"])
def test_memberships_equal_the_plain_formulas(kind):
    g = torch.Generator().manual_seed(0)
    x = torch.rand(400, generator=g, dtype=torch.float64) * 8 - 4
    count = len(MEMBERSHIP_PARAMS[kind])
    raw = torch.rand(count, generator=g, dtype=torch.float64) * 4 - 2
    if kind in ("triangular", "trapezoidal"):
        raw = raw.sort().values
    else:
        raw = raw.abs() + 0.3  # positive widths and slopes
    torch.testing.assert_close(
        mf.MEMBERSHIPS[kind](x, *raw), membership_reference(kind, x, *raw), atol=1e-12, rtol=0
    )


def test_gradient_is_exactly_zero_on_flat_parts():
    x = torch.tensor([-1.0, 0.25, 1.0, 1.2, 4.0], dtype=torch.float64, requires_grad=True)
    args = [torch.tensor(v, dtype=torch.float64) for v in (0.0, 0.5, 1.5, 3.0)]
    mf.trapezoidal(x, *args).sum().backward()
    # outside the support and on the plateau (0.5 … 1.5) the slope is 0, exactly
    assert x.grad[[0, 2, 3, 4]].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert float(x.grad[1]) == pytest.approx(2.0)  # on the rising side: 1 / (b - a)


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
    with pytest.raises(ValueError, match="unknown T-norm 'yager'; valid: 'product', 'min', 'luk"):
        mf.get_t_norm("yager")
    assert math.isclose(float(mf.MEMBERSHIPS["bell"](torch.tensor(0.0), 1.0, 2.0, 0.0)), 1.0)
