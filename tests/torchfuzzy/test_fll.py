"""FLL export and import, checked against pyfuzzylite itself (a dev dependency)."""

import glob
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import fuzzylite as fl
import numpy as np
import pytest
import torch

from tests.test_docs import doc_block
from torchfuzzy import ANFIS, FIS, GaussianFFN
from torchfuzzy.fis import JOINT_CONTROL_RULES
from torchfuzzy.fll import FllError
from torchfuzzy.membership import HEDGES, S_PAIRS, T_PAIRS

ROOT = Path(__file__).resolve().parents[2]
F64 = torch.float64

MAMDANI = """# torchfuzzy FIS type=mamdani inputs=service,food outputs=tip,mood integration=midpoint resolution=500 and=product or=probor aggregation=probor implication=product
RANGE service: 0 10 clip
RANGE food: 0 10
TERM service poor: gaussian(c=0, sigma=1.5)
TERM service good: gaussian(c=5, sigma=1.5)
TERM service excellent: gaussian(c=10, sigma=1.5)
TERM food rancid: trapezoidal(a=-inf, b=-inf, c=1, d=3)
TERM food delicious: trapezoidal(a=7, b=9, c=inf, d=inf)
RANGE tip: 0 30
TERM tip cheap: triangular(a=0, b=5, c=10)
TERM tip average: triangular(a=10, b=15, c=20)
TERM tip generous: bell(a=5, b=2, c=25)
RANGE mood: -1 1
TERM mood sad: sigmoid(a=-8, c=0)
TERM mood glad: sigmoid(a=8, c=0)
IF service IS poor OR food IS rancid THEN tip IS cheap, mood IS sad
IF service IS good THEN tip IS average WEIGHT 0.8
IF (service IS excellent OR food IS delicious) AND food IS NOT rancid THEN tip IS generous, mood IS glad
"""  # noqa: E501

SUGENO = """# torchfuzzy FIS type=sugeno inputs=x,y outputs=u and=min or=max
RANGE x: -1 1 clip
TERM x neg: bell(a=0.6, b=2, c=-1)
TERM x pos: bell(a=0.6, b=2, c=1)
TERM y low: sigmoid(a=-5, c=0)
TERM y high: sigmoid(a=5, c=0)
TERM u flat: 0.5
TERM u slope: 2*x - y + 0.25
TERM u steep: -3*y
IF x IS neg AND y IS somewhat low THEN u IS flat
IF x IS pos OR y IS high THEN u IS slope WITH 0.6
IF x IS extremely pos AND y IS NOT high THEN u IS steep
"""


def _grid(low, high, n=9):
    axes = [torch.linspace(lo, hi, n, dtype=F64) for lo, hi in zip(low, high)]
    return torch.cartesian_prod(*axes).reshape(-1, len(low))


def _pyfuzzylite(fll_text: str, x: torch.Tensor) -> torch.Tensor:
    engine = fl.FllImporter().from_string(fll_text)
    for column, variable in zip(x.T, engine.input_variables):
        variable.value = column.numpy()
    engine.process()
    values = [np.atleast_1d(np.asarray(o.value, dtype=float)) for o in engine.output_variables]
    return torch.stack([torch.from_numpy(v) for v in values], 1)


def _learnt_ffn():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(400, 2, generator=g, dtype=F64) * 2 - 1
    y = torch.cat([(3 * x[:, :1]).sin() * x[:, 1:], x.sum(1, keepdim=True)], 1)
    return GaussianFFN(2, 12, 2, dtype=F64).initialize(x, y, generator=g).to_fis(["p", "q"])


SYSTEMS = {
    "mamdani": (lambda: FIS.from_text(MAMDANI, dtype=F64), ([-2, -1], [12, 11])),
    "sugeno": (lambda: FIS.from_text(SUGENO, dtype=F64), ([-1.5, -2], [1.5, 2])),
    "table-8.2": (
        lambda: FIS.from_text(
            JOINT_CONTROL_RULES.replace("outputs=command", "outputs=command integration=midpoint"),
            dtype=F64,
        ),
        ([0, -3.1, 0], [3.1, 3.1, 2]),
    ),
    "gaussian-ffn": (_learnt_ffn, ([-1, -1], [1, 1])),
}


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_pyfuzzylite_computes_the_exported_system_to_1e9(name):
    make, (low, high) = SYSTEMS[name]
    fis = make()
    x = _grid(low, high, 7 if len(low) == 3 else 15)
    ours = fis(x)
    assert torch.isfinite(ours).all()
    theirs = _pyfuzzylite(fis.to_fll(name.replace("-", "_").replace(".", "_")), x)
    assert float((ours - theirs).abs().max()) <= 1e-9
    # and back: FLL → FIS gives the same numbers, and the same FLL
    again = FIS.from_fll(fis.to_fll(), dtype=F64)
    torch.testing.assert_close(again(x), ours, rtol=0, atol=1e-12)
    assert again.to_fll() == fis.to_fll()


def test_a_learnt_anfis_exports_to_the_same_numbers():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(300, 2, generator=g, dtype=F64) * 2 - 1
    y = (2 * x[:, :1]).sin() + x[:, 1:] ** 2
    model = ANFIS(2, 3, 1, dtype=F64).initialize(x, y).fit(x, y, epochs=5)
    fis = model.to_fis(["u", "v"], ["w"])
    torch.testing.assert_close(fis(x), model(x), rtol=0, atol=1e-9)
    theirs = _pyfuzzylite(fis.to_fll(), x)
    assert float((theirs - model(x)).abs().max()) <= 1e-9


def test_a_gaussian_ffn_as_fis_text_evaluates_to_the_module():
    g = torch.Generator().manual_seed(2)
    x = torch.rand(200, 3, generator=g, dtype=F64) * 4 - 2
    y = x.sin().sum(1, keepdim=True)
    ffn = GaussianFFN(3, 10, 1, dtype=F64).initialize(x, y, generator=g)
    text = ffn.to_fis().to_text()
    assert text.startswith("# torchfuzzy FIS type=sugeno inputs=x1,x2,x3 outputs=y1")
    assert float((FIS.from_text(text, dtype=F64)(x) - ffn(x)).abs().max()) <= 1e-9


NORM_BASE = """Engine: norms
InputVariable: a
  enabled: true
  range: 0 1
  lock-range: false
  term: up Triangle 0 1 1
InputVariable: b
  enabled: true
  range: 0 1
  lock-range: false
  term: up Triangle 0 1 1
OutputVariable: y
  enabled: true
  range: 0 1
  lock-range: false
  aggregation: {aggregation}
  defuzzifier: {defuzzifier} 200
  default: nan
  lock-previous: false
  term: lo Triangle 0 0 0.7
  term: hi Triangle 0.3 1 1
RuleBlock: rules
  enabled: true
  conjunction: {conjunction}
  disjunction: {disjunction}
  implication: {implication}
  activation: General
  rule: if a is {hedge} up and b is up then y is lo
  rule: if a is up or b is not up then y is hi
  rule: if (a is not up or b is very up) and a is somewhat up then y is hi with 0.7
"""


@pytest.mark.parametrize(
    "t_norm, s_norm, hedge, defuzzifier",
    [
        (t, s, h, d)
        for (t, s), h, d in zip(
            [(t, s) for t in sorted(T_PAIRS) for s in sorted(S_PAIRS)],
            [*HEDGES] * 20,
            ["Centroid", "MeanOfMaximum", "SmallestOfMaximum", "LargestOfMaximum", "Bisector"] * 20,
        )
    ],
)
def test_every_norm_hedge_and_defuzzifier_agrees_with_pyfuzzylite(
    t_norm, s_norm, hedge, defuzzifier
):
    from torchfuzzy.fll import S_NORM_NAMES, T_NORM_NAMES

    text = NORM_BASE.format(
        aggregation=S_NORM_NAMES[s_norm],
        defuzzifier=defuzzifier,
        conjunction=T_NORM_NAMES[t_norm],
        disjunction=S_NORM_NAMES[s_norm],
        implication=T_NORM_NAMES[t_norm],
        hedge=hedge,
    )
    fis = FIS.from_fll(text, dtype=F64)
    x = _grid([0.05, 0.05], [0.95, 0.95], 10)
    ours, theirs = fis(x), _pyfuzzylite(text, x)
    both_nan = ours.isnan() & theirs.isnan()
    assert float((ours - theirs).abs().where(~both_nan, 0.0).max()) <= 1e-9


def test_what_fll_holds_and_a_fis_cannot_is_refused_by_line():
    text = NORM_BASE.format(aggregation="Maximum", defuzzifier="Centroid", conjunction="Minimum",
                            disjunction="Maximum", implication="Minimum", hedge="very")  # fmt: skip
    with pytest.raises(FllError, match=r"line 6: unsupported term type 'Ramp'"):
        FIS.from_fll(text.replace("term: up Triangle 0 1 1", "term: up Ramp 0 1", 1))
    with pytest.raises(FllError, match="line 6: term heights are not supported"):
        FIS.from_fll(text.replace("term: up Triangle 0 1 1", "term: up Triangle 0 1 1 0.5", 1))
    with pytest.raises(FllError, match="lock-previous is not supported"):
        FIS.from_fll(text.replace("lock-previous: false", "lock-previous: true"))
    with pytest.raises(ValueError, match="unsupported FLL activation 'Highest"):
        FIS.from_fll(text.replace("activation: General", "activation: Highest 1"))
    with pytest.raises(FllError, match="line 30: hedges in a consequent are not supported"):
        FIS.from_fll(text.replace("then y is hi with 0.7", "then y is very hi with 0.7"))
    hedged = FIS.from_text(MAMDANI.replace("mood IS glad", "mood IS very glad"))
    with pytest.raises(ValueError, match="FLL cannot hold this system's hedged consequents"):
        hedged.to_fll()
    with pytest.raises(FllError, match="triangular parameters a, b, c must be in non-decreasing"):
        FIS.from_fll(text.replace("term: up Triangle 0 1 1", "term: up Triangle 1 0 1", 1))


def test_a_trapezoid_rule_system_warns_on_export():
    fis = FIS.from_text(JOINT_CONTROL_RULES, dtype=F64)
    with pytest.warns(UserWarning, match="pyfuzzylite by the midpoint rule"):
        text = fis.to_fll()
    x = _grid([0, -3.1, 0], [3.1, 3.1, 2], 5)
    gap = float((fis(x) - _pyfuzzylite(text, x)).abs().max())
    assert 1e-9 < gap < 1e-3  # the quadrature error, no more


def test_the_tipping_example_prints_what_the_guide_says():
    example = doc_block("tipping-example")
    run = subprocess.run([sys.executable, "-c", example], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout == doc_block("tipping-output", language="")
    ours, theirs = (float(v) for v in re.findall(r"= ([0-9.]+)", run.stdout)[:2])
    assert math.isclose(ours, theirs, rel_tol=0, abs_tol=1e-9)


def test_pyfuzzylites_own_examples_read_to_its_numbers_or_are_refused_by_name():
    """Every example engine pyfuzzylite ships: what a FIS can hold evaluates to pyfuzzylite's
    numbers on random inputs within each variable's range; the rest (other term types,
    lock-previous, hedged consequents, …) is refused with a message naming the line."""
    folder = os.path.join(os.path.dirname(fl.__file__), "examples")
    files = sorted(glob.glob(os.path.join(folder, "**", "*.fll"), recursive=True))
    assert len(files) > 50
    read = 0
    for path in files:
        text = Path(path).read_text()
        try:
            fis = FIS.from_fll(text, dtype=F64)
        except ValueError as error:
            assert str(error).startswith("FLL"), (path, str(error))
            continue
        engine = fl.FllImporter().from_string(text)
        g = torch.Generator().manual_seed(0)
        spans = [
            (v.minimum, v.maximum) if np.isfinite([v.minimum, v.maximum]).all() else (-1, 1)
            for v in engine.input_variables
        ]
        x = torch.stack(
            [torch.rand(100, generator=g, dtype=F64) * (hi - lo) + lo for lo, hi in spans], 1
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # some examples leave inputs no rule reaches
            ours = fis(x)
        theirs = _pyfuzzylite(text, x)
        both_nan = ours.isnan() & theirs.isnan()
        gap = (ours - theirs).abs().where(~both_nan, 0.0).nan_to_num(nan=math.inf)
        assert float(gap.max()) <= 1e-9, path
        read += 1
    assert read >= 30  # of the 61 examples of pyfuzzylite 8.0.6, 32 read
