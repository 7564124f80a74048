import pytest
import torch

from tests.torchfuzzy.conformance import check_function
from torchfuzzy import MLP, NNC, RBF, GaussianFFN


def _data(n=24, d=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, d, generator=g, dtype=torch.float64) * 2 - 1
    y = torch.stack([x.sum(1).sin(), x.prod(1)], 1)
    return x, y


def make_mlp(dtype):
    torch.manual_seed(0)
    return MLP(3, (5, 4), 2, slope=1.5, threshold=0.2, dtype=dtype)


def make_mlp_sigmoid(dtype):
    torch.manual_seed(0)
    return MLP(3, (6,), 2, output="sigmoid", output_range=(-0.1, 0.1), dtype=dtype)


def make_rbf(dtype):
    torch.manual_seed(0)
    x, y = _data(60)
    return RBF(3, 6, 2, dtype=dtype).fit(
        x.to(dtype), y.to(dtype), generator=torch.Generator().manual_seed(1)
    )


def make_ffn(dtype):
    torch.manual_seed(0)
    x, y = _data(60)
    return GaussianFFN(3, 5, 2, dtype=dtype).initialize(
        x.to(dtype), y.to(dtype), generator=torch.Generator().manual_seed(1)
    )


def make_nnc(mode, bias=0.0):
    def make(dtype):
        x, y = _data(200, seed=3)
        nnc = NNC(3, 2, radius=0.4, sigma=0.5, mode=mode, bias=bias, dtype=dtype)
        nnc.fit(x.to(dtype), y.to(dtype))
        return nnc.add_nodes(
            torch.zeros(1, 3, dtype=dtype), torch.zeros(1, 2, dtype=dtype), sigma=0.2
        )

    return make


CASES = {
    "mlp": (make_mlp, True),
    "mlp-sigmoid": (make_mlp_sigmoid, True),
    "rbf": (make_rbf, True),
    "ffn": (make_ffn, True),
    "nnc-mean": (make_nnc("mean"), True),
    "nnc-first": (make_nnc("first", bias=0.1), True),
    "nnc-max": (make_nnc("max", bias=0.1), True),
    # winner-takes-all is piecewise: its gradient jumps where the winner changes
    "nnc-wta": (make_nnc("wta", bias=0.1), False),
}


@pytest.mark.parametrize("name", CASES)
def test_conformance(name):
    make, differentiable = CASES[name]
    x, _ = _data(16, seed=7)
    check_function(make, x, differentiable)


@pytest.mark.parametrize("name", ["mlp", "rbf", "ffn", "nnc-mean"])
def test_vmap_and_compile_free_paths(name):
    module = CASES[name][0](torch.float64)
    x, _ = _data(8, seed=9)
    torch.testing.assert_close(torch.func.vmap(module)(x), module(x))
