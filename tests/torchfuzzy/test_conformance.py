import pytest
import torch

from tests.torchfuzzy.conformance import check_function
from torchfuzzy import ANFIS, FIS, MLP, NNC, RBF, TSK, GaussianFFN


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


def make_anfis(membership, n_terms=2, rules="grid", n_rules=None, order=1, t_norm="product"):
    def make(dtype):
        torch.manual_seed(0)
        x, y = _data(80, seed=4)
        model = ANFIS(3, n_terms, 2, membership, rules, n_rules, t_norm, order, dtype=dtype)
        return model.initialize(
            x.to(dtype), y.to(dtype), generator=torch.Generator().manual_seed(2)
        )

    return make


def make_tsk(firing, layer_norm=False):
    def make(dtype):
        torch.manual_seed(0)
        x, y = _data(80, seed=5)
        model = TSK(3, 6, 2, firing=firing, layer_norm=layer_norm, dtype=dtype)
        return model.initialize(
            x.to(dtype), y.to(dtype), generator=torch.Generator().manual_seed(2)
        )

    return make


FIS_TEXT = """# torchfuzzy FIS type={type} inputs=a,b,c outputs=u,v and={and_}
TERM a low: gaussian(c=-0.5, sigma=0.6)
TERM a high: bell(a=0.7, b=2, c=0.5)
TERM b low: sigmoid(a=-3, c=0)
TERM b high: sigmoid(a=3, c=0)
TERM c mid: gaussian(c=0, sigma=1)
RANGE u: -2 2
RANGE v: -1 1
{outputs}
IF a IS low AND b IS high THEN u IS neg, v IS pos
IF a IS high OR c IS NOT mid THEN u IS pos
IF b IS low THEN v IS neg WEIGHT 0.5
"""
MAMDANI_OUTPUTS = """TERM u neg: gaussian(c=-1, sigma=0.5)
TERM u pos: gaussian(c=1, sigma=0.5)
TERM v neg: gaussian(c=-0.5, sigma=0.3)
TERM v pos: gaussian(c=0.5, sigma=0.3)"""
SUGENO_OUTPUTS = """TERM u neg: -1
TERM u pos: 0.5*a + -0.25*c + 1
TERM v neg: -0.5
TERM v pos: 2*b + 0.5"""


def make_fis(kind):
    def make(dtype):
        outputs = MAMDANI_OUTPUTS if kind == "mamdani" else SUGENO_OUTPUTS
        text = FIS_TEXT.format(type=kind, and_="product", outputs=outputs)
        return FIS.from_text(text, dtype=dtype)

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
    "anfis-bell-grid": (make_anfis("bell"), True),
    "anfis-gaussian-scatter-order0": (
        make_anfis("gaussian", rules="scatter", n_rules=5, order=0),
        True,
    ),
    "anfis-sigmoid-mixed-terms": (make_anfis("sigmoid", n_terms=(2, 3, 1)), True),
    # piecewise-linear terms and the min T-norm have kinks: no gradcheck
    "anfis-triangular-min": (make_anfis("triangular", (3, 2, 2), t_norm="min"), False),
    "anfis-trapezoidal": (make_anfis("trapezoidal", 3), False),
    "tsk-htsk": (make_tsk("htsk"), True),
    "tsk-product": (make_tsk("product"), True),
    # the ReLU after the layer norm has a kink
    "tsk-layer-norm": (make_tsk("htsk", layer_norm=True), False),
    "fis-sugeno": (make_fis("sugeno"), True),
    # Mamdani: min implication and max aggregation are piecewise
    "fis-mamdani": (make_fis("mamdani"), False),
}


@pytest.mark.parametrize("name", CASES)
def test_conformance(name):
    make, differentiable = CASES[name]
    x, _ = _data(16, seed=7)
    check_function(make, x, differentiable)


@pytest.mark.parametrize("name", ["mlp", "rbf", "ffn", "nnc-mean", "anfis-bell-grid"])
def test_vmap_and_compile_free_paths(name):
    module = CASES[name][0](torch.float64)
    x, _ = _data(8, seed=9)
    torch.testing.assert_close(torch.func.vmap(module)(x), module(x))
