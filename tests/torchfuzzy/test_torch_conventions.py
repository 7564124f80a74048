"""The torch conventions a user expects of every layer: autocast, pickling, meta device,
reset_parameters, state dicts that refuse a module they do not fit."""

import io
import pickle

import pytest
import torch

from torchfuzzy import ANFIS, FIS, MLP, NNC, RBF, GaussianFFN
from torchfuzzy.fis import JOINT_CONTROL_RULES


def _layers(x, y):
    return {
        "mlp": MLP(2, [8], 1),
        "rbf": RBF(2, 6, 1).fit(x, y),
        "ffn": GaussianFFN(2, 6, 1).initialize(x, y),
        "anfis": ANFIS(2, 2, 1).initialize(x, y),
        "nnc": NNC(2, 1, radius=0.2, sigma=0.2).fit(x, y),
        "fis": FIS.from_text(
            JOINT_CONTROL_RULES.replace("inputs=next_joint_angle,", "inputs=")
            .replace("next_joint_angle IS small AND ", "")
            .replace("next_joint_angle IS large AND ", "")
            .replace("TERM next_joint_angle small: sigmoid(a=-12, c=1.5707963)\n", "")
            .replace("TERM next_joint_angle large: sigmoid(a=12, c=1.5707963)\n", "")
        ),
    }


@pytest.fixture(scope="module")
def data():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(64, 2, generator=g)
    return x, (3 * x).sin().sum(1, keepdim=True)


@pytest.mark.parametrize("name", ["mlp", "rbf", "ffn", "anfis", "nnc", "fis"])
def test_every_layer_runs_under_autocast(name, data):
    x, y = data
    layer = _layers(x, y)[name]
    linear = torch.nn.Linear(2, 2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        h = linear(x)
        assert h.dtype == torch.bfloat16  # what the layer receives under autocast
        out = layer(h)
    assert out.shape == (64, 1) and torch.isfinite(out.float()).all()
    plain = layer(linear(x))
    torch.testing.assert_close(out.float(), plain, rtol=0.05, atol=0.05)


@pytest.mark.parametrize("name", ["mlp", "rbf", "ffn", "anfis", "nnc", "fis"])
def test_every_layer_pickles_and_saves_whole(name, data):
    x, y = data
    layer = _layers(x, y)[name]
    again = pickle.loads(pickle.dumps(layer))  # what spawn multiprocessing does
    torch.testing.assert_close(again(x), layer(x), rtol=0, atol=0)
    buffer = io.BytesIO()
    torch.save(layer, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=False)
    torch.testing.assert_close(loaded(x), layer(x), rtol=0, atol=0)


@pytest.mark.parametrize(
    "make",
    [
        lambda: MLP(2, [8], 1),
        lambda: RBF(2, 6, 1),
        lambda: GaussianFFN(2, 6, 1),
        lambda: ANFIS(2, 3, 1),
        lambda: ANFIS(2, 3, 1, rules="scatter", n_rules=4),
        lambda: NNC(2, 1, radius=0.2, sigma=0.2),
        lambda: FIS.from_text(JOINT_CONTROL_RULES),
    ],
)
def test_construction_on_the_meta_device(make):
    with torch.device("meta"):
        module = make()
    tensors = [*module.parameters(), *module.buffers()]
    assert tensors and all(t.is_meta for t in tensors)


def test_anfis_reset_parameters_returns_to_the_constructed_state(data):
    x, y = data
    fresh = ANFIS(2, 3, 1)
    trained = ANFIS(2, 3, 1).initialize(x, y).fit(x, y, epochs=3)
    assert not torch.allclose(trained(x), fresh(x))
    trained.reset_parameters()
    torch.testing.assert_close(trained(x), fresh(x), rtol=0, atol=0)
    # meta → real memory → reset gives the same module as building it there
    with torch.device("meta"):
        lazy = GaussianFFN(2, 6, 1)
    lazy.to_empty(device="cpu")
    torch.manual_seed(3)
    lazy.reset_parameters()
    torch.manual_seed(3)
    torch.testing.assert_close(lazy(x), GaussianFFN(2, 6, 1)(x), rtol=0, atol=0)


def test_nnc_state_dict_refuses_another_mode_or_bias(data):
    x, y = data
    saved = NNC(2, 1, radius=0.2, sigma=0.2, mode="max", bias=0.1).fit(x, y).state_dict()
    with pytest.raises(ValueError, match="saved from an NNC with mode='max', but this NNC has"):
        NNC(2, 1, radius=0.2, sigma=0.2, mode="mean", bias=0.1).load_state_dict(saved)
    with pytest.raises(ValueError, match="saved from an NNC with bias=0.1"):
        NNC(2, 1, radius=0.2, sigma=0.2, mode="max").load_state_dict(saved)
    same = NNC(2, 1, radius=0.2, sigma=0.2, mode="max", bias=0.1)
    same.load_state_dict(saved)
    assert same.n_nodes > 0
    # a state dict saved before the settings were stored still loads
    old = {k: v for k, v in saved.items() if k != "_extra_state"}
    NNC(2, 1, radius=0.2, sigma=0.2, mode="mean").load_state_dict(old)


def test_nnc_with_many_nodes_runs_under_torch_compile():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3000, 3, generator=g)
    nnc = NNC(3, 1, radius=0.05, sigma=0.05).fit(x, x.sum(1, keepdim=True))
    assert nnc.n_nodes >= 512  # the neighbour-search path, not the small dense one
    queries = torch.rand(200, 3, generator=g)
    compiled = torch.compile(nnc)
    torch.testing.assert_close(compiled(queries), nnc(queries), rtol=0, atol=0)
