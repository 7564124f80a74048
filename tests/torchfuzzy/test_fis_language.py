"""The FIS rule language: connectives, hedges, norms, ranges, linear consequents, training."""

import math
import re

import pytest
import torch

from torchfuzzy import FIS, RuleSyntaxError
from torchfuzzy.membership import HEDGES, S_PAIRS, T_PAIRS, trapezoidal

F64 = torch.float64

# three inputs with a term each whose membership at the probe points is easy to state
BASE = """# torchfuzzy FIS type=sugeno inputs=a,b,c outputs=u {settings}
TERM a hi: trapezoidal(a=0, b=1, c=inf, d=inf)
TERM b hi: trapezoidal(a=0, b=1, c=inf, d=inf)
TERM c hi: trapezoidal(a=0, b=1, c=inf, d=inf)
TERM u one: 1
TERM u two: 2
{rules}
"""


def _sugeno(rules, settings=""):
    return FIS.from_text(BASE.format(settings=settings, rules=rules), dtype=F64)


def test_or_not_and_parentheses_mix_as_written():
    # a, b, c memberships are the inputs themselves on [0, 1]
    x = torch.tensor([[0.2, 0.7, 0.4], [0.9, 0.1, 0.6]], dtype=F64)
    a, b, c = x.T
    fis = _sugeno(
        "IF a IS hi OR b IS hi AND c IS NOT hi THEN u IS one\n"  # AND binds tighter
        "IF (a IS hi OR b IS hi) AND c IS NOT hi THEN u IS two\n"
        "IF NOT_A: a IS hi THEN u IS one\n".replace("IF NOT_A: ", "NOT_A: IF "),
        "and=product or=probor",
    )
    w = fis.firing_strengths(x)
    probor = lambda p, q: p + q - p * q  # noqa: E731
    torch.testing.assert_close(w[:, 0], probor(a, b * (1 - c)))
    torch.testing.assert_close(w[:, 1], probor(a, b) * (1 - c))
    assert fis.rule_list[2].name == "NOT_A"
    # the same input twice in one rule is fine with OR
    twice = _sugeno("IF a IS hi OR a IS NOT hi THEN u IS one")
    torch.testing.assert_close(twice.firing_strengths(x)[:, 0], torch.maximum(a, 1 - a))


@pytest.mark.parametrize("hedge", list(HEDGES))
def test_hedges_apply_from_the_term_outwards(hedge):
    x = torch.tensor([[0.2, 0.0, 0.0], [0.7, 0.0, 0.0]], dtype=F64)
    a = x[:, 0]
    expected = {
        "not": 1 - a,
        "very": a**2,
        "somewhat": a.sqrt(),
        "extremely": torch.where(a <= 0.5, 2 * a**2, 1 - 2 * (1 - a) ** 2),
        "seldom": torch.where(a <= 0.5, (a / 2).sqrt(), 1 - ((1 - a) / 2).sqrt()),
    }[hedge]
    fis = _sugeno(f"IF a IS {hedge.upper()} hi THEN u IS one")
    torch.testing.assert_close(fis.firing_strengths(x)[:, 0], expected)
    stacked = _sugeno(f"IF a IS very {hedge} hi THEN u IS one")  # very(hedge(hi))
    torch.testing.assert_close(stacked.firing_strengths(x)[:, 0], expected**2)


def test_hedges_have_finite_gradients_where_a_membership_is_zero():
    fis = _sugeno("IF a IS somewhat hi AND b IS seldom hi THEN u IS one")
    x = torch.tensor([[-1.0, -1.0, 0.0]], dtype=F64, requires_grad=True)
    fis.firing_strengths(x).sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("norm", sorted(set(T_PAIRS) | set(S_PAIRS)))
def test_every_norm_by_hand(norm):
    p, q = torch.tensor([0.3, 1.0, 0.8, 0.0], dtype=F64), torch.tensor([0.6, 0.4, 0.5, 0.7])
    q = q.to(F64)
    t_expected = {
        "min": torch.minimum(p, q),
        "product": p * q,
        "lukasiewicz": (p + q - 1).clamp_min(0),
        "einstein": p * q / (2 - (p + q - p * q)),
        "hamacher": p * q / (p + q - p * q),
        "drastic": torch.tensor([0.0, 0.4, 0.0, 0.0], dtype=F64),
        "nilpotent": torch.tensor([0.0, 0.4, 0.5, 0.0], dtype=F64),
    }
    s_expected = {
        "max": torch.maximum(p, q),
        "probor": p + q - p * q,
        "bounded_sum": (p + q).clamp_max(1),
        "unbounded_sum": p + q,
        "normalized_sum": (p + q) / (p + q).clamp_min(1),
        "einstein": (p + q) / (1 + p * q),
        "hamacher": torch.tensor([0.3 + 0.6 - 0.36, 1.0, 0.5 / 0.6, 0.7], dtype=F64)
        / torch.tensor([1 - 0.18, 1.0, 1.0, 1.0], dtype=F64),
        "drastic": torch.tensor([1.0, 1.0, 1.0, 0.7], dtype=F64),
        "nilpotent": torch.tensor([0.6, 1.0, 1.0, 0.7], dtype=F64),
    }
    x = torch.stack([p, q, torch.zeros_like(p)], 1)
    if norm in T_PAIRS:
        fis = _sugeno("IF a IS hi AND b IS hi THEN u IS one", f"and={norm}")
        torch.testing.assert_close(fis.firing_strengths(x)[:, 0], t_expected[norm])
    if norm in S_PAIRS and norm != "unbounded_sum":
        fis = _sugeno("IF a IS hi OR b IS hi THEN u IS one", f"or={norm}")
        torch.testing.assert_close(fis.firing_strengths(x)[:, 0], s_expected[norm])
    if norm == "unbounded_sum":  # an aggregation: the summed sets pass 1
        expected = s_expected[norm]
        assert float(expected[2]) > 1
        torch.testing.assert_close(T_PAIRS["min"](p, q) * 0 + S_PAIRS[norm](p, q), expected)


def test_rule_weights_scale_sugeno_and_mamdani_firing():
    x = torch.tensor([[0.8, 0.3, 0.0]], dtype=F64)
    sugeno = _sugeno("IF a IS hi THEN u IS one WEIGHT 0.25\nIF b IS hi THEN u IS two with 0.5")
    torch.testing.assert_close(sugeno.firing_strengths(x)[0], torch.tensor([0.2, 0.15], dtype=F64))
    w1, w2 = 0.2, 0.15
    torch.testing.assert_close(sugeno(x)[0, 0], torch.tensor((w1 + 2 * w2) / (w1 + w2), dtype=F64))
    mamdani = FIS.from_text(
        BASE.format(settings="", rules="IF a IS hi THEN u IS low WEIGHT 0.5")
        .replace("type=sugeno", "type=mamdani")
        .replace("TERM u one: 1\nTERM u two: 2", "RANGE u: 0 1\nTERM u low: triangular(0, 0, 1)"),
        dtype=F64,
    )
    torch.testing.assert_close(mamdani.firing_strengths(x)[0], torch.tensor([0.4], dtype=F64))


def test_infinite_shoulders_are_shoulders_not_nan():
    x = torch.tensor([-100.0, 0.0, 5.0, 7.5, 10.0, 1e6], dtype=F64, requires_grad=True)
    inf = torch.tensor(math.inf, dtype=F64)
    t = lambda v: torch.tensor(float(v), dtype=F64)  # noqa: E731
    right = trapezoidal(x, t(5), t(10), inf, inf)
    left = trapezoidal(x, -inf, -inf, t(5), t(10))
    assert right.tolist() == [0.0, 0.0, 0.0, 0.5, 1.0, 1.0]
    assert left.tolist() == [1.0, 1.0, 1.0, 0.5, 0.0, 0.0]
    (right + left).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_ranges_clip_or_pass_inputs():
    text = (
        "# torchfuzzy FIS type=sugeno inputs=x outputs=u\n"
        "RANGE x: 0 10 {policy}\n"
        "TERM x up: triangular(a=0, b=10, c=20)\n"
        "TERM u lin: 2*x + 1\n"
        "IF x IS up THEN u IS lin\n"
    )
    x = torch.tensor([[15.0], [5.0]], dtype=F64)
    clipped = FIS.from_text(text.format(policy="clip"), dtype=F64)
    passed = FIS.from_text(text.format(policy="pass"), dtype=F64)
    assert clipped.memberships(x)[:, 0].tolist() == [1.0, 0.5]
    assert passed.memberships(x)[:, 0].tolist() == [0.5, 0.5]
    assert clipped(x)[:, 0].tolist() == [21.0, 11.0]  # the linear output sees the clipped x
    assert passed(x)[:, 0].tolist() == [31.0, 11.0]
    sugeno_out = text.format(policy="") + "RANGE u: 0 20 CLIP\n"
    assert FIS.from_text(sugeno_out, dtype=F64)(x)[:, 0].tolist() == [20.0, 11.0]
    with pytest.raises(RuleSyntaxError, match="a range's policy is clip or pass"):
        FIS.from_text(text.format(policy="wrap"))


@pytest.mark.parametrize(
    "term, message",
    [
        ("triangular(5, 0, 0)", "must be in non-decreasing order"),
        ("trapezoidal(a=0, b=2, c=1, d=3)", "must be in non-decreasing order"),
        ("gaussian(c=0, sigma=0)", "sigma must not be 0"),
        ("gaussian(c=inf, sigma=1)", "must be finite"),
        ("triangular(a=0, b=nan, c=1)", "must not be NaN"),
    ],
)
def test_bad_parameters_are_refused_with_the_column(term, message):
    text = BASE.format(settings="", rules="IF a IS hi THEN u IS one").replace(
        "TERM b hi: trapezoidal(a=0, b=1, c=inf, d=inf)", f"TERM b hi: {term}"
    )
    with pytest.raises(RuleSyntaxError, match=message) as info:
        FIS.from_text(text)
    assert "line 3, column 12" in str(info.value)  # the term


@pytest.mark.parametrize(
    "written, coefficients",
    [
        ("0.5*a - 0.25*b + 1", (0.5, -0.25, 0.0, 1.0)),
        ("2*a+1", (2.0, 0.0, 0.0, 1.0)),
        ("a + 1", (1.0, 0.0, 0.0, 1.0)),
        ("-a - c*3", (-1.0, 0.0, -3.0, 0.0)),
        ("0.5*a + -0.25*b", (0.5, -0.25, 0.0, 0.0)),
        ("1e-3", (0.0, 0.0, 0.0, 1e-3)),
    ],
)
def test_linear_consequents_parse_as_written(written, coefficients):
    text = BASE.format(settings="", rules="IF a IS hi THEN u IS one").replace(
        "TERM u one: 1", f"TERM u one: {written}"
    )
    fis = FIS.from_text(text, dtype=F64)
    assert fis.output_linear[0].tolist() == list(coefficients)


@pytest.mark.parametrize(
    "written, message, column",
    [
        ("2*a 1", "expected '+' or '-'", 17),
        ("2*d + 1", "unknown input; known: a, b, c", 15),
        ("2* + 1", "expected input", 16),
        ("2*a + ", "expected 'mf(…)', a number", 17),
    ],
)
def test_linear_consequent_errors_name_line_and_column(written, message, column):
    text = BASE.format(settings="", rules="IF a IS hi THEN u IS one").replace(
        "TERM u one: 1", f"TERM u one: {written}"
    )
    with pytest.raises(RuleSyntaxError, match=re.escape(message)) as info:
        FIS.from_text(text)
    assert f"line 5, column {column}" in str(info.value)


def test_keywords_are_case_insensitive_and_comments_run_to_the_end_of_the_line():
    upper = BASE.format(settings="", rules="IF a IS hi AND b IS NOT hi THEN u IS two WEIGHT 0.5")
    lower = (
        "# torchfuzzy FIS type=sugeno inputs=a,b,c outputs=u   # a comment after the header\n"
        "term a hi: trapezoidal(a=0, b=1, c=inf, d=inf)# no space needed\n"
        "Term b hi: trapezoidal(0, 1, inf, inf)  # positional parameters\n"
        "TERM c hi: trapezoidal(a=0, b=1, c=inf, d=inf)\n"
        "range c: 0 1 Pass\n"
        "# a whole-line comment\n"
        "TERM u one: 1\nTERM u two: 2\n"
        "if a is hi and b is not hi then u is two with 0.5  # a weight, pyfuzzylite's way\n"
    )
    x = torch.rand(20, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(
        FIS.from_text(lower, dtype=F64)(x), FIS.from_text(upper, dtype=F64)(x), rtol=0, atol=0
    )
    with pytest.raises(RuleSyntaxError, match="unknown setting 'colour'"):
        FIS.from_text(lower.replace("outputs=u", "outputs=u colour=red"))


def test_to_text_reads_back_to_the_same_outputs():
    text = (
        "# torchfuzzy FIS type=mamdani inputs=a,b outputs=u and=einstein or=hamacher "
        "aggregation=bounded_sum implication=product resolution=301 default=0.5\n"
        "RANGE a: -1 1 clip\n"
        "TERM a lo: bell(a=0.5, b=2, c=-0.5)\nTERM a hi: gaussian(c=0.5, sigma=0.4)\n"
        "TERM b lo: sigmoid(a=-4, c=0)\nTERM b hi: trapezoidal(a=0, b=0.5, c=inf, d=inf)\n"
        "RANGE u: 0 1\n"
        "TERM u small: triangular(a=0, b=0, c=0.6)\nTERM u big: triangular(a=0.4, b=1, c=1)\n"
        "IF a IS very lo OR (b IS hi AND a IS NOT hi) THEN u IS small WEIGHT 0.7\n"
        "IF a IS hi AND b IS somewhat lo THEN u IS extremely big\n"
    )
    fis = FIS.from_text(text, dtype=F64)
    again = FIS.from_text(fis.to_text(), dtype=F64)
    x = torch.rand(50, 2, dtype=F64, generator=torch.Generator().manual_seed(1)) * 3 - 1.5
    torch.testing.assert_close(again(x), fis(x), rtol=0, atol=0)
    assert again.to_text() == fis.to_text()


def test_a_trainable_fis_learns_and_prints_what_it_learnt():
    text = (
        "# torchfuzzy FIS type=sugeno inputs=x outputs=y and=product\n"
        "TERM x lo: gaussian(c=-0.5, sigma=0.5)\nTERM x hi: gaussian(c=0.5, sigma=0.5)\n"
        "TERM y down: 0\nTERM y up: 1\n"
        "IF x IS lo THEN y IS down\nIF x IS hi THEN y IS up\n"
    )
    frozen = FIS.from_text(text, dtype=F64)
    assert not list(frozen.parameters())
    fis = FIS.from_text(text, dtype=F64, trainable=True)
    assert sorted(n for n, _ in fis.named_parameters()) == ["_in_gaussian", "output_linear"]
    x = torch.linspace(-1, 1, 101, dtype=F64)[:, None]
    target = 3 * x - 0.5
    optimiser = torch.optim.Adam(fis.parameters(), lr=0.05)
    first = torch.nn.functional.mse_loss(fis(x), target).item()
    for _ in range(200):
        optimiser.zero_grad()
        loss = torch.nn.functional.mse_loss(fis(x), target)
        loss.backward()
        optimiser.step()
    assert loss.item() < first / 20
    printed = fis.to_text()
    assert "TERM y up: 1\n" not in printed  # the consequents moved and print as they are now
    torch.testing.assert_close(FIS.from_text(printed, dtype=F64)(x), fis(x), rtol=0, atol=0)
    assert float(torch.nn.functional.mse_loss(frozen(x), target)) == pytest.approx(first)


def test_a_nan_input_is_refused_not_passed_on():
    fis = _sugeno("IF a IS hi THEN u IS one")
    with pytest.raises(ValueError, match="x contains NaN or Inf"):
        fis(torch.tensor([[0.5, math.nan, 0.0]], dtype=F64))
