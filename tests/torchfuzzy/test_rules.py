import pytest
import torch

from torchfuzzy import NNC, RBF, GaussianFFN, RuleSyntaxError, from_rules_text
from torchfuzzy.rules import linguistic_labels, parse_rules_text


def _data(n=300, dtype=torch.float32):
    g = torch.Generator().manual_seed(0)
    x = torch.rand(n, 3, generator=g, dtype=dtype) * 6 - 3
    return x, torch.stack([x.sum(1).sin(), x[:, 0] * x[:, 1]], 1)


def _models(dtype):
    x, y = _data(dtype=dtype)
    gen = torch.Generator().manual_seed(0)
    nnc = NNC(3, 2, radius=0.8, sigma=0.6, mode="max", bias=0.02, dtype=dtype).fit(x, y)
    nnc.add_nodes(torch.zeros(2, 3, dtype=dtype), torch.zeros(2, 2, dtype=dtype), sigma=0.1)
    return {
        "ffn": GaussianFFN(3, 8, 2, dtype=dtype).initialize(x, y, generator=gen),
        "rbf": RBF(3, 10, 2, dtype=dtype).fit(x, y, generator=gen),
        "nnc": nnc,
    }


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", ["ffn", "rbf", "nnc"])
def test_round_trip_reproduces_outputs(name, dtype):
    module = _models(dtype)[name]
    x, _ = _data(100, dtype)
    text = module.rules_text(input_names=["q1", "q2", "q3"], output_names=["dq1", "dq2"], labels=3)
    rebuilt = from_rules_text(text, dtype=dtype)
    assert type(rebuilt) is type(module)
    torch.testing.assert_close(rebuilt(x), module(x), rtol=1e-5, atol=1e-6)


def test_text_reads_like_the_spec():
    module = _models(torch.float64)["ffn"]
    text = module.rules_text(
        input_names=["q1", "q2", "q3"], output_names=["dq1", "dq2"], precision=2
    )
    lines = text.splitlines()
    assert lines[0] == "# torchfuzzy GaussianFFN inputs=q1,q2,q3 outputs=dq1,dq2"
    assert lines[1].startswith("R1: IF q1 is about ") and " AND q2 is about " in lines[1]
    assert " THEN dq1 = " in lines[1] and ", dq2 = " in lines[1]
    assert len(lines) == 1 + 8


def test_nnc_text_keeps_counts_fixed_nodes_and_settings():
    nnc = _models(torch.float64)["nnc"]
    parsed = parse_rules_text(nnc.rules_text())
    assert parsed.settings["mode"] == "max" and float(parsed.settings["bias"]) == 0.02
    assert [r.attributes.get("fixed", False) for r in parsed.rules].count(True) == 2
    assert [r.attributes["count"] for r in parsed.rules] == nnc.counts.tolist()


def test_linguistic_labels_pick_the_nearest_of_k():
    centers = torch.tensor([[-1.0], [-0.2], [0.1], [0.9]])
    assert linguistic_labels(centers, 3) == [["low"], ["medium"], ["medium"], ["high"]]
    assert linguistic_labels(centers, ["neg", "pos"]) == [["neg"], ["neg"], ["pos"], ["pos"]]
    with pytest.raises(ValueError, match="labels must be one of"):
        linguistic_labels(centers, 6)


def test_pruning_by_firing_strength_on_data():
    ffn = GaussianFFN(1, 3, 1, dtype=torch.float64)
    with torch.no_grad():
        ffn.centers.copy_(torch.tensor([[0.0], [1.0], [50.0]]))
    x = torch.rand(200, 1, dtype=torch.float64)
    rules = ffn.rules(x=x, min_firing=0.01)
    assert [r.name for r in rules] == ["R1", "R2"]
    assert all(r.firing > 0.01 for r in rules)
    assert "# firing" in ffn.rules_text(x=x)


def test_hand_written_rules_parse():
    text = """# torchfuzzy GaussianFFN inputs=a,b outputs=y
    R1: IF a is low about -1 (±0.5) AND b is about 2e-1 (±1) THEN y = 3
    # a comment
    R2: IF b is about 0 (±1) AND a is high about 1 (±0.5) THEN y = -3
    """
    ffn = from_rules_text(text, dtype=torch.float64)
    assert ffn.n_rules == 2
    out = ffn(torch.tensor([[-1.0, 0.2], [1.0, 0.0]], dtype=torch.float64))
    assert out[0].item() > 2.9 and out[1].item() < -2.9


@pytest.mark.parametrize(
    "line, message, token",
    [
        ("R1: IF a is about x (±1) THEN y = 1", "expected a number", "x"),
        ("R1: IF a is about 1 ±1 THEN y = 1", "expected '\\(±W\\)'", "±1"),
        ("R1: IF a is near 1 THEN y = 1", "expected 'about C", "1"),
        ("R1: IF a is about 1 (±1) y = 1", "missing THEN", "<end of line>"),
        ("R1: IF a about 1 (±1) THEN y = 1", "expected 'input is", "a"),
        ("R1: IF a is about 1 (±1) THEN y = one", "expected a number", "one"),
        ("R1 IF a is about 1 (±1) THEN y = 1", "expected 'NAME: IF", "R1"),
    ],
)
def test_syntax_errors_point_at_the_token(line, message, token):
    text = f"# torchfuzzy GaussianFFN inputs=a outputs=y\n{line}\n"
    with pytest.raises(RuleSyntaxError, match=message) as info:
        from_rules_text(text)
    assert "line 2" in str(info.value) and repr(token) in str(info.value)


def test_structural_errors():
    with pytest.raises(ValueError, match="no '# torchfuzzy <Kind>"):
        from_rules_text("R1: IF a is about 1 (±1) THEN y = 1")
    with pytest.raises(ValueError, match="unknown model kind 'Fuzzy'"):
        from_rules_text("# torchfuzzy Fuzzy inputs=a outputs=y\n")
    with pytest.raises(ValueError, match="one term for each input"):
        from_rules_text(
            "# torchfuzzy GaussianFFN inputs=a,b outputs=y\nR1: IF a is about 1 (±1) THEN y = 1\n"
        )
    with pytest.raises(ValueError, match="needs a 'BIAS: …' line"):
        from_rules_text(
            "# torchfuzzy RBF inputs=a outputs=y\nR1: IF a is about 1 (±1) THEN y = 1\n"
        )
    with pytest.raises(ValueError, match="input_names must be 3 distinct names"):
        _models(torch.float64)["ffn"].rules_text(input_names=["a", "a", "b"])


def test_plus_minus_is_written_either_way():
    text = "# torchfuzzy GaussianFFN inputs=a outputs=y\nR1: IF a is about 1 ({pm}0.5) THEN y = 3\n"
    unicode, ascii = (from_rules_text(text.format(pm=pm)) for pm in ("±", "+-"))
    x = torch.linspace(-1, 3, 9, dtype=unicode.dtype)[:, None]
    torch.testing.assert_close(unicode(x), ascii(x), rtol=0, atol=0)


def test_one_rule_language_for_models_and_fis():
    from torchfuzzy import ANFIS, FIS
    from torchfuzzy.fis import JOINT_CONTROL_RULES

    # a FIS rule base is rule text too
    fis = from_rules_text(JOINT_CONTROL_RULES)
    assert isinstance(fis, FIS) and fis.rules_text() == FIS.from_text(JOINT_CONTROL_RULES).to_text()
    # a model's terms may be defined once, on TERM lines, and named by their labels; the
    # keywords read in either case
    inline = """# torchfuzzy GaussianFFN inputs=a,b outputs=y
R1: IF a is low about -1 (±0.5) AND b is about 0.2 (±1) THEN y = 3
R2: IF a is high about 1 (±0.5) AND b is about 0.2 (±1) THEN y = -3
"""
    defined = """# torchfuzzy GaussianFFN inputs=a,b outputs=y
TERM a low: about -1 (+-0.5)
TERM a high: about 1 (±0.5)
TERM b mid: about 0.2 (±1)
R1: IF a IS low AND b IS mid THEN y = 3
R2: IF a is high AND b is mid THEN y = -3  # the same rules
"""
    x = torch.rand(30, 2, generator=torch.Generator().manual_seed(0)) * 4 - 2
    torch.testing.assert_close(from_rules_text(defined)(x), from_rules_text(inline)(x))
    with pytest.raises(RuleSyntaxError, match="a has no TERM 'mid'; known: high, low"):
        from_rules_text(defined.replace("IF a is high", "IF a is mid"))
    # ANFIS shares its grid's terms: each is written once
    g = torch.Generator().manual_seed(1)
    data = torch.rand(200, 2, generator=g, dtype=torch.float64)
    anfis = ANFIS(2, 3, 1, dtype=torch.float64).initialize(data, data.sum(1, keepdim=True))
    text = anfis.rules_text()
    assert text.count("TERM ") == 6 and text.count("bell(") == 6
    # the FIS reads the models that are Sugeno systems, to the same outputs
    for model in (anfis, GaussianFFN(2, 5, 1, dtype=torch.float64).initialize(data, data[:, :1])):
        as_fis = FIS.from_text(model.rules_text(), dtype=torch.float64)
        assert float((as_fis(data) - model(data)).abs().max()) <= 1e-9
    nnc = NNC(2, 1, radius=0.3, sigma=0.3).fit(data.float(), data[:, :1].float())
    with pytest.raises(ValueError, match="a NNC rule base is not a fuzzy inference system"):
        FIS.from_text(nnc.rules_text())


def test_a_rebuilt_module_has_the_default_dtype():
    module = _models(torch.float64)["ffn"]
    rebuilt = from_rules_text(module.rules_text())
    assert rebuilt.dtype == torch.get_default_dtype() == torch.float32
    x, _ = _data(20, torch.float32)
    torch.testing.assert_close(rebuilt(x), module(x.double()).float(), rtol=1e-4, atol=1e-5)
    assert from_rules_text(module.rules_text(), dtype=torch.float64).dtype == torch.float64
