import math

import pytest
import torch

from tests.torchfuzzy.test_conformance import FIS_TEXT, MAMDANI_OUTPUTS, SUGENO_OUTPUTS
from torchfuzzy import FIS, RuleSyntaxError
from torchfuzzy.fis import JOINT_CONTROL_RULES, defuzzify
from torchfuzzy.membership import MEMBERSHIPS

# Table 8.2: (next joint angle > π/2, tip angle > 0, tip radius > 0.8) → command
TABLE_8_2 = {
    (0, 0, 0): -1,
    (0, 0, 1): +1,
    (0, 1, 0): -1,
    (0, 1, 1): +1,
    (1, 0, 0): -1,
    (1, 0, 1): -1,
    (1, 1, 0): -1,
    (1, 1, 1): +1,
}


def test_table_8_2_rule_base_from_text():
    fis = FIS.from_text(JOINT_CONTROL_RULES, dtype=torch.float64)
    assert len(fis.rule_list) == 8 and fis.type == "mamdani"
    cases = list(TABLE_8_2)
    x = torch.tensor(
        [[(2.6 if a else 0.6), (0.9 if t else -0.9), (1.4 if r else 0.3)] for a, t, r in cases],
        dtype=torch.float64,
    )
    out = fis(x)[:, 0]
    expected = torch.tensor([TABLE_8_2[c] for c in cases], dtype=torch.float64)
    torch.testing.assert_close(out, expected, atol=2e-3, rtol=0)
    # between the crisp cases the command moves smoothly from -1 to +1
    sweep = torch.stack(
        [torch.full((50,), 0.6), torch.full((50,), 0.9), torch.linspace(0.3, 1.4, 50)], 1
    ).double()
    command = fis(sweep)[:, 0]
    assert bool((command[1:] >= command[:-1] - 1e-9).all())


def _reference(text_kind, x):
    """The FIS_TEXT rule base evaluated by hand, sample by sample (product AND, max OR)."""
    mf = {name: kind.fn for name, kind in MEMBERSHIPS.items()}
    t = lambda v: torch.tensor(float(v), dtype=torch.float64)  # noqa: E731
    out = []
    for a, b, c in x.tolist():
        a_low = float(mf["gaussian"](t(a), t(-0.5), t(0.6)))
        a_high = float(mf["bell"](t(a), t(0.7), t(2), t(0.5)))
        b_low = float(mf["sigmoid"](t(b), t(-3), t(0)))
        b_high = float(mf["sigmoid"](t(b), t(3), t(0)))
        c_mid = float(mf["gaussian"](t(c), t(0), t(1)))
        w = [a_low * b_high, max(a_high, 1 - c_mid), 0.5 * b_low]
        if text_kind == "sugeno":
            u = (w[0] * -1 + w[1] * (0.5 * a - 0.25 * c + 1)) / (w[0] + w[1])
            v = (w[0] * (2 * b + 0.5) + w[2] * -0.5) / (w[0] + w[2])
        else:

            def centroid(low, high, sets):
                grid = torch.linspace(low, high, 1001, dtype=torch.float64)
                agg = torch.zeros_like(grid)
                for weight, (cc, s) in sets:
                    agg = torch.maximum(
                        agg, torch.minimum(t(weight), mf["gaussian"](grid, t(cc), t(s)))
                    )
                return float((agg * grid).sum() / agg.sum())

            u = centroid(-2, 2, [(w[0], (-1, 0.5)), (w[1], (1, 0.5))])
            v = centroid(-1, 1, [(w[0], (0.5, 0.3)), (w[2], (-0.5, 0.3))])
        out.append([u, v])
    return torch.tensor(out, dtype=torch.float64)


@pytest.mark.parametrize("kind", ["sugeno", "mamdani"])
def test_batched_inference_matches_hand_computation(kind):
    outputs = MAMDANI_OUTPUTS if kind == "mamdani" else SUGENO_OUTPUTS
    fis = FIS.from_text(
        FIS_TEXT.format(type=kind, and_="product", outputs=outputs), dtype=torch.float64
    )
    x = torch.rand(64, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 4 - 2
    torch.testing.assert_close(fis(x), _reference(kind, x), rtol=1e-9, atol=1e-9)


def test_defuzzification_methods():
    universe = torch.linspace(0, 10, 101, dtype=torch.float64)
    plateau = torch.clamp(torch.minimum(universe - 2, 8 - universe), 0, 1)[None]  # 3…7 flat
    assert float(defuzzify(plateau, universe, "centroid")) == pytest.approx(5.0)
    assert float(defuzzify(plateau, universe, "bisector")) == pytest.approx(5.0, abs=0.1)
    assert float(defuzzify(plateau, universe, "mom")) == pytest.approx(5.0)
    assert float(defuzzify(plateau, universe, "som")) == pytest.approx(3.0)
    assert float(defuzzify(plateau, universe, "lom")) == pytest.approx(7.0)
    empty = torch.zeros(1, 101, dtype=torch.float64)
    assert float(defuzzify(empty, universe, "centroid")) == 5.0
    with pytest.raises(ValueError, match="unknown defuzzification 'median'"):
        defuzzify(plateau, universe, "median")


def _error(text):
    with pytest.raises(RuleSyntaxError) as info:
        FIS.from_text(text)
    return str(info.value)


def test_syntax_errors_point_at_the_token():
    header = "# torchfuzzy FIS type=sugeno inputs=a,b outputs=u\n"
    terms = "TERM a low: gaussian(c=0, sigma=1)\nTERM b low: sigmoid(a=1, c=0)\nTERM u one: 1\n"
    message = _error(header + terms + "IF a IS low AND b IS lo THEN u IS one\n")
    assert "line 5, column 22" in message and "b has no term 'lo'" in message
    message = _error(header + terms + "IF a IS low AND b IS low OR a IS low THEN u IS one\n")
    assert "one connective" in message and "'OR'" in message
    message = _error(header + terms + "IF a IS low u IS one\n")
    assert "expected THEN" in message and "column 13" in message
    message = _error(header + terms + "IF c IS low THEN u IS one\n")
    assert "unknown input" in message and "'c'" in message
    message = _error(
        header + "TERM a low: gaussian(c=0, s=1)\n" + terms + "IF a IS low THEN u IS one"
    )
    assert "gaussian takes parameters c, sigma" in message
    message = _error(header + "TERM a low: cone(c=0)\nIF a IS low THEN u IS one")
    assert "unknown membership function" in message
    message = _error(header + terms + "IF a IS low THEN u IS one WEIGHT 2\n")
    assert "WEIGHT must lie in [0, 1]" in message
    message = _error("TERM a low: gaussian(c=0, sigma=1)\n")
    assert "header first" in message


def test_configuration_errors():
    text = FIS_TEXT.format(type="mamdani", and_="product", outputs=MAMDANI_OUTPUTS)
    with pytest.raises(ValueError, match=r"RANGE line: missing for \['v'\]"):
        FIS.from_text(text.replace("RANGE v: -1 1\n", ""))
    with pytest.raises(ValueError, match="unknown T-norm \\(and=\\) 'lukasiewicz'"):
        FIS.from_text(text.replace("and=product", "and=lukasiewicz"))
    with pytest.raises(ValueError, match="Sugeno output terms must be constants"):
        FIS.from_text(text.replace("type=mamdani", "type=sugeno"))
    fis = FIS.from_text(text)
    with pytest.raises(TypeError, match="floating-point"):
        fis(torch.zeros(3, 3, dtype=torch.long))


def test_firing_strengths_show_an_uncovered_input():
    fis = FIS.from_text(JOINT_CONTROL_RULES)
    w = fis.firing_strengths(torch.tensor([[0.5, 0.5, 0.5]]))
    assert w.shape == (1, 8) and float(w.sum()) > 0
    assert math.isfinite(float(fis(torch.tensor([0.5, 0.5, 0.5]))))
