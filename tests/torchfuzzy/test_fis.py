import functools
import math
import warnings

import pytest
import torch

from tests.torchfuzzy.test_conformance import FIS_TEXT, MAMDANI_OUTPUTS, SUGENO_OUTPUTS
from torchfuzzy import FIS, RuleSyntaxError
from torchfuzzy.fis import JOINT_CONTROL_RULES, defuzzify
from torchfuzzy.reference import MEMBERSHIP_PARAMS, membership_reference

F64 = torch.float64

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
    mf = {name: functools.partial(membership_reference, name) for name in MEMBERSHIP_PARAMS}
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
                trapezoid = agg * torch.where((grid == low) | (grid == high), 0.5, 1.0)
                return float((trapezoid * grid).sum() / trapezoid.sum())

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
    message = _error(header + terms + "IF (a IS low AND b IS low OR a IS low THEN u IS one\n")
    assert "expected ')'" in message and "column 39" in message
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
    with pytest.raises(ValueError, match="unknown T-norm \\(conjunction, and=\\) 'yager'"):
        FIS.from_text(text.replace("and=product", "and=yager"))
    with pytest.raises(ValueError, match="aggregation=sum is ambiguous: write bounded_sum"):
        FIS.from_text(text.replace("and=product", "and=product aggregation=sum"))
    with pytest.raises(ValueError, match="Sugeno output terms must be constants"):
        FIS.from_text(text.replace("type=mamdani", "type=sugeno"))
    fis = FIS.from_text(text)
    with pytest.raises(TypeError, match="floating-point"):
        fis(torch.zeros(3, 3, dtype=torch.long))


def test_typed_constructor_equals_the_rule_text():
    """FIS(...) from the parser's records and typed settings is the system from_text builds
    from the same text, and the constructor refuses bad settings by name."""
    from torchfuzzy.fis_text import parse_fis_text

    text = FIS_TEXT.format(type="mamdani", and_="product", outputs=MAMDANI_OUTPUTS)
    d = parse_fis_text(text)
    assert d.options["conjunction"] == "product" and d.options["type"] == "mamdani"
    built = FIS(d.inputs, d.outputs, d.terms, d.rules, d.ranges, **d.options, dtype=F64)
    x = torch.rand(64, built.in_features, dtype=F64, generator=torch.Generator().manual_seed(0))
    assert torch.equal(built(x), FIS.from_text(text, dtype=F64)(x))
    assert built.to_text() == FIS.from_text(text, dtype=F64).to_text()
    args = (d.inputs, d.outputs, d.terms, d.rules, d.ranges)
    with pytest.raises(TypeError, match="resolution must be an int"):
        FIS(*args, resolution=10.5)
    with pytest.raises(ValueError, match="resolution must be at most 100000 points"):
        FIS(*args, resolution=10**9)
    with pytest.raises(TypeError, match="inputs must be a non-empty list of names"):
        FIS("x,y,z", *args[1:])
    with pytest.raises(ValueError, match="outputs name a variable twice"):
        FIS(d.inputs, ["u", "u"], *args[2:])
    with pytest.raises(ValueError, match="'IF' is a keyword"):
        FIS(["IF", *d.inputs[1:]], *args[1:])
    with pytest.raises(TypeError, match="default must be a number"):
        FIS(*args, default="0")
    with pytest.raises(ValueError, match="unknown mamdani defuzzification 'wtaver'"):
        FIS(*args, defuzzification="wtaver")


# A two-rule base whose terms have vertical edges on either side (closed: the edge point is
# in the term), evaluated at P1 (both rules fire) and P0 (no rule fires).
TWO_RULES = """# torchfuzzy FIS type={type} inputs=x,y outputs=u and={and_} or={or_} {extra}
TERM x lo: trapezoidal(a=0, b=0, c=1, d=1.5)
TERM x hi: trapezoidal(a=1, b=2, c=3, d=3)
TERM y lo: triangular(a=0, b=0, c=1)
TERM y hi: triangular(a=1.5, b=2, c=2)
RANGE u: 0 4
{outputs}
IF x IS lo AND y IS lo THEN u IS small
IF x IS hi OR y IS lo THEN u IS big
"""
TWO_RULE_MAMDANI = (
    "TERM u small: triangular(a=0, b=1, c=2)\nTERM u big: triangular(a=0.5, b=2, c=4)"
)
TWO_RULE_SUGENO = "TERM u small: 1\nTERM u big: 2*x + 1"
P1, P2, P0 = (1.25, 0.25), (1.0, 0.0), (3.5, 1.2)
# at P2 both rules fire fully (x lo = 1 at its shoulder, y lo = 1 on its vertical edge), so
# the summed output sets exceed 1 where they overlap
# at P1: x lo = 0.5, x hi = 0.25, y lo = 0.75 (y hi = 0)
FIRING_P1 = {
    ("min", "max"): (0.5, 0.75),
    ("product", "max"): (0.375, 0.75),
    ("min", "probor"): (0.5, 1 - 0.75 * 0.25),
    ("product", "probor"): (0.375, 1 - 0.75 * 0.25),
}


def _two_rules(kind, and_="min", or_="max", extra=""):
    outputs = TWO_RULE_SUGENO if kind == "sugeno" else TWO_RULE_MAMDANI
    text = TWO_RULES.format(type=kind, and_=and_, or_=or_, extra=extra, outputs=outputs)
    return FIS.from_text(text, dtype=torch.float64)


@pytest.mark.parametrize("and_, or_", list(FIRING_P1))
def test_two_rule_firing_strengths_by_hand(and_, or_):
    fis = _two_rules("mamdani", and_, or_)
    w = fis.firing_strengths(torch.tensor([P1, P0], dtype=torch.float64))
    torch.testing.assert_close(
        w, torch.tensor([FIRING_P1[and_, or_], (0.0, 0.0)], dtype=torch.float64)
    )
    # the vertical right edge of `x hi` at x = 3 is closed, and 0 just beyond
    edge = fis.memberships(torch.tensor([[3.0, 0.0], [3.0001, 0.0]], dtype=torch.float64))
    assert edge[:, 1].tolist() == [1.0, 0.0]


@pytest.mark.parametrize("and_, or_", list(FIRING_P1))
def test_sugeno_wtaver_and_wtsum_by_hand(and_, or_):
    w1, w2 = FIRING_P1[and_, or_]
    f1, f2 = 1.0, 2 * P1[0] + 1  # u small = 1, u big = 2x + 1
    x = torch.tensor([P1, P0], dtype=torch.float64)
    wtaver = _two_rules("sugeno", and_, or_, "defuzzification=wtaver")(x)[:, 0]
    wtsum = _two_rules("sugeno", and_, or_, "defuzzification=wtsum")(x)[:, 0]
    # no rule fires at P0: the default, NaN (pyfuzzylite's convention)
    expected = [(w1 * f1 + w2 * f2) / (w1 + w2), math.nan]
    torch.testing.assert_close(wtaver, torch.tensor(expected, dtype=torch.float64), equal_nan=True)
    expected = [w1 * f1 + w2 * f2, math.nan]
    torch.testing.assert_close(wtsum, torch.tensor(expected, dtype=torch.float64), equal_nan=True)


def _mamdani_by_hand(w, implication, aggregation, points=1001):
    """Centroid of the aggregated output on the RANGE grid, one point at a time."""
    total = moment = 0.0
    for k in range(points):
        u = 4 * k / (points - 1)
        small = max(0.0, min(u, 2 - u))  # triangular(0, 1, 2)
        big = max(0.0, min((u - 0.5) / 1.5, (4 - u) / 2))  # triangular(0.5, 2, 4)
        cut = [min(w[0], small), min(w[1], big)]
        if implication == "product":
            cut = [w[0] * small, w[1] * big]
        if aggregation == "max":
            mu = max(cut)
        elif aggregation == "bounded_sum":
            mu = min(1.0, cut[0] + cut[1])
        elif aggregation == "unbounded_sum":
            mu = cut[0] + cut[1]
        else:  # probor
            mu = 1 - (1 - cut[0]) * (1 - cut[1])
        weight = 0.5 if k in (0, points - 1) else 1.0  # the trapezoid rule
        total, moment = total + weight * mu, moment + weight * mu * u
    return moment / total


@pytest.mark.parametrize("implication", ["min", "product"])
@pytest.mark.parametrize("aggregation", ["max", "bounded_sum", "unbounded_sum", "probor"])
@pytest.mark.parametrize("and_, or_", [("min", "max"), ("product", "probor")])
def test_mamdani_implication_and_aggregation_by_hand(implication, aggregation, and_, or_):
    extra = f"implication={implication} aggregation={aggregation}"
    fis = _two_rules("mamdani", and_, or_, extra)
    out = fis(torch.tensor([P1, P2, P0], dtype=torch.float64))[:, 0]
    expected = _mamdani_by_hand(FIRING_P1[and_, or_], implication, aggregation)
    assert float(out[0]) == pytest.approx(expected, abs=1e-12)
    assert float(out[1]) == pytest.approx(_mamdani_by_hand((1.0, 1.0), implication, aggregation))
    assert math.isnan(float(out[2]))  # no rule fires: the default, NaN


def test_the_choices_change_the_output():
    # the hand computations above must be able to tell the options apart at P1
    values = {
        (i, a): _mamdani_by_hand(FIRING_P1["min", "max"], i, a)
        for i in ("min", "product")
        for a in ("max", "bounded_sum", "probor")
    }
    assert len({round(v, 6) for v in values.values()}) == 6
    # at P2 the summed sets pass 1, so the cap of `bounded_sum` matters
    capped = _mamdani_by_hand((1.0, 1.0), "min", "bounded_sum")
    assert abs(capped - _mamdani_by_hand((1.0, 1.0), "min", "probor")) > 1e-3
    assert abs(capped - _mamdani_by_hand((1.0, 1.0), "min", "unbounded_sum")) > 1e-3


def test_state_dict_round_trip_reproduces_outputs():
    # a FIS of the same rule structure but other term parameters takes the saved state
    saved = _two_rules("mamdani", "product", "probor")
    other = FIS.from_text(
        TWO_RULES.format(
            type="mamdani", and_="product", or_="probor", extra="", outputs=TWO_RULE_MAMDANI
        )
        .replace("c=1, d=1.5", "c=0.5, d=2.5")
        .replace("a=1.5, b=2, c=2", "a=1, b=1.5, c=3"),
        dtype=torch.float64,
    )
    x = torch.tensor([P1, P2, P0, (2.2, 1.7)], dtype=torch.float64)
    assert not torch.allclose(other(x), saved(x))
    other.load_state_dict(saved.state_dict())
    torch.testing.assert_close(other(x), saved(x), rtol=0, atol=0, equal_nan=True)


def test_the_centroid_integrates_by_the_trapezoid_rule():
    """μ(u) = 1 − u/10 on [0, 10]: the exact centroid is 10/3.  The trapezoid rule on 1001
    points is within 1e-5 of it (3.3e-6); weighing the end points fully (the plain sum) is 3.3e-3
    off, towards the end where μ = 1."""
    universe = torch.linspace(0, 10, 1001, dtype=torch.float64)
    mu = (1 - universe / 10)[None]
    value = float(defuzzify(mu, universe, "centroid"))
    assert value == pytest.approx(10 / 3, abs=1e-5)
    plain = float((mu * universe).sum() / mu.sum())
    assert abs(plain - 10 / 3) > 1e-3  # the case tells the two rules apart


def test_no_rule_firing_gives_the_default_and_warns_once():
    x = torch.tensor([P1, P0, P0], dtype=torch.float64)
    fis = _two_rules("mamdani")
    with pytest.warns(RuntimeWarning, match="no rule fired for 2 of 3 inputs"):
        out = fis(x)[:, 0]
    assert math.isfinite(float(out[0])) and math.isnan(float(out[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per system: not again
        fis(x)
    chosen = _two_rules("mamdani", extra="default=0.25")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a chosen default is no surprise: no warning
        assert chosen(x)[1:, 0].tolist() == [0.25, 0.25]
    sugeno = _two_rules("sugeno", extra="default=-1")
    assert sugeno(x)[1:, 0].tolist() == [-1.0, -1.0]
    with pytest.raises(ValueError, match="default= must be a number or nan"):
        _two_rules("mamdani", extra="default=middle")
