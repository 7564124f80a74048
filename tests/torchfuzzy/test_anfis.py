import copy
import re

import pytest
import torch

from torchfuzzy import ANFIS, from_rules_text
from torchfuzzy.anfis import (
    JangStepRule,
    MembershipLayer,
    NormalisationLayer,
    RuleLayer,
    SumLayer,
    TSKConsequent,
    rmse,
)
from torchfuzzy.datasets import (
    JANG_DATA,
    load_jang_file,
    mackey_glass_series,
    published_model_rules_text,
)
from torchfuzzy.reference import anfis_hybrid_epoch_reference, anfis_reference

DATA = JANG_DATA


def _mg():
    return load_jang_file(DATA / "mackey_glass.trn"), load_jang_file(DATA / "mackey_glass.chk")


def _reference(model, x):
    params = {k: v.detach() for k, v in model.membership.params.items()}
    c = model.consequent
    return anfis_reference(
        x,
        model.membership.kind_name,
        params,
        model.rule_layer.term_index,
        c.constants.detach(),
        None if c.coefficients is None else c.coefficients.detach(),
        model.rule_layer.t_norm_name,
    )


def test_published_model_reproduces_jangs_errors():
    text = published_model_rules_text(DATA / "published_model.json")
    model = from_rules_text(text, dtype=torch.float64)
    assert from_rules_text(text).dtype == torch.get_default_dtype()  # without dtype=
    assert isinstance(model, ANFIS) and model.n_rules == 16 and model.partition == "grid"
    assert model.term_names == [["SMALL", "LARGE"]] * 4
    (x_trn, y_trn), (x_chk, y_chk) = _mg()
    with torch.no_grad():
        assert rmse(model(x_trn), y_trn) == pytest.approx(0.00148, rel=0.02)
        assert rmse(model(x_chk), y_chk) == pytest.approx(0.00163, rel=0.02)
        # the per-rule reference loop agrees with the vectorised network
        torch.testing.assert_close(model(x_chk), _reference(model, x_chk)[0])


@pytest.mark.parametrize(
    "config",
    [
        dict(membership="bell", n_terms=3),
        dict(membership="gaussian", n_terms=(2, 3, 4), t_norm="min"),
        dict(membership="triangular", n_terms=(3, 2, 2)),
        dict(membership="trapezoidal", n_terms=2, order=0),
        dict(membership="sigmoid", n_terms=(2, 1, 3)),
        dict(membership="gaussian", rules="scatter", n_rules=6),
    ],
)
def test_forward_matches_per_rule_reference(config):
    g = torch.Generator().manual_seed(0)
    x = torch.rand(200, 3, generator=g, dtype=torch.float64) * 4 - 2
    y = torch.stack([x.sum(1).sin(), x[:, 0] * x[:, 1]], 1)
    model = ANFIS(3, out_features=2, dtype=torch.float64, **config)
    model.initialize(x, y, generator=g)
    with torch.no_grad():  # perturb so that nothing is at its symmetric initial value
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g, dtype=p.dtype) * 0.05)
    out, normalised = _reference(model, x)
    torch.testing.assert_close(model(x), out)
    torch.testing.assert_close(model.normalised_firing(x), normalised)


def test_layers_compose_into_the_same_network():
    model = ANFIS(2, (3, 2), 1, dtype=torch.float64)
    x = torch.rand(50, 2, dtype=torch.float64) * 2 - 1
    model.initialize(x, x.prod(1, keepdim=True))
    layers = [model.membership, model.rule_layer, NormalisationLayer()]
    mu = layers[0](x)
    assert mu.shape == (50, 2, 3)
    normalised = layers[2](layers[1](mu))
    out = SumLayer()(model.consequent(x, normalised))
    torch.testing.assert_close(out, model(x))
    # stand-alone layers, as a user would build them
    custom = torch.nn.ModuleDict(
        {
            "mf": MembershipLayer(2, (3, 2), "gaussian"),
            "rules": RuleLayer(RuleLayer.grid([3, 2])),
            "tsk": TSKConsequent(2, 6, 4),
        }
    )
    w = custom["rules"](custom["mf"](x.float()))
    assert w.shape == (50, 6)
    assert SumLayer()(custom["tsk"](x.float(), NormalisationLayer()(w))).shape == (50, 4)


def test_grid_order_is_jangs_first_input_slowest():
    index = RuleLayer.grid([2, 3])
    assert index.tolist() == [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2]]


def test_underflowing_firing_strengths_stay_finite_and_ordered():
    model = ANFIS(4, 2, 1, membership="gaussian", dtype=torch.float32)
    with torch.no_grad():
        model.membership.params["sigma"].fill_(0.01)
        model.consequent.constants.copy_(torch.arange(16.0)[:, None])
    x = torch.tensor([[50.0, -40.0, 30.0, 45.0]])  # every membership is exp(-1e7): 0 in float32
    assert float(model.membership(x).detach().max()) == 0.0  # the plain product would be 0/0
    out = model(x)
    assert torch.isfinite(out).all()
    # the nearest rule wins: terms at -1 (SMALL) and +1 (LARGE) → bits 1, 0, 1, 1 = rule 11
    assert float(out.detach()) == pytest.approx(11.0)
    normalised = model.normalised_firing(x)
    assert torch.isfinite(normalised).all() and float(normalised.detach().sum()) == pytest.approx(
        1.0
    )
    model(x).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_outside_every_triangle_is_finite():
    model = ANFIS(2, 2, 1, membership="triangular", order=0)
    with torch.no_grad():
        model.consequent.constants.copy_(torch.tensor([[1.0], [2.0], [4.0], [9.0]]))
    out = model(torch.tensor([[100.0, -100.0]]))
    # every membership is 0: every rule fires equally (at the floor), so the output is the
    # mean of the rules' constants
    torch.testing.assert_close(out, torch.tensor([[4.0]]))


def test_inputs_of_very_different_scales():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(400, 2, generator=g, dtype=torch.float64) * torch.tensor([1e-3, 1e3])
    y = (x[:, :1] * 3e3).sin() + x[:, 1:] / 1e3
    model = ANFIS(2, 3, 1, dtype=torch.float64).initialize(x, y).fit(x, y, epochs=30)
    assert rmse(model(x), y) < 0.05


def test_least_squares_step_is_optimal_for_the_premises():
    (x, y), _ = _mg()
    model = ANFIS(4, 2, 1, dtype=torch.float64).initialize(x, y)
    best = rmse(model(x), y)
    for _ in range(5):
        other = copy.deepcopy(model)
        with torch.no_grad():
            other.consequent.constants.add_(torch.randn_like(other.consequent.constants) * 1e-3)
        assert rmse(other(x), y) > best
    ridged = copy.deepcopy(model).fit_consequents(x, y, ridge=10.0)
    assert rmse(ridged(x), y) > best  # the penalty pulls away from the LSE optimum
    theta = ridged.consequent.get_theta()
    assert float(theta.detach().norm()) < float(model.consequent.get_theta().detach().norm())


def test_hybrid_epoch_matches_the_reference():
    (x, y), _ = _mg()
    model = ANFIS(4, 2, 1, dtype=torch.float64).initialize(x)
    start = {k: v.detach().clone() for k, v in model.membership.params.items()}
    rule = JangStepRule(model.premise_parameters(), 0.05, increase=1.0, decrease=1.0)
    model.fit(x, y, epochs=3, optimizer=rule)
    params = start
    for _ in range(3):
        params, coefficients, constants, _ = anfis_hybrid_epoch_reference(
            x, y, "bell", params, model.rule_layer.term_index, 0.05
        )
    for k, v in params.items():
        torch.testing.assert_close(model.membership.params[k].detach(), v, rtol=1e-7, atol=1e-9)


def test_hybrid_learning_improves_mackey_glass_and_records_history():
    (x, y), (xc, yc) = _mg()
    model = ANFIS(4, 2, 1, dtype=torch.float64).initialize(x)
    seen = []
    model.fit(x, y, epochs=40, x_check=xc, y_check=yc, callback=lambda e, f: seen.append(e))
    history = model.history_
    assert len(history["train_rmse"]) == 41 and len(history["check_rmse"]) == 41
    assert seen == list(range(41))
    assert history["train_rmse"][-1] < 0.8 * history["train_rmse"][0]
    assert history["check_rmse"][-1] < 0.0025


def test_backprop_and_torch_optimisers_train_too():
    (x, y), _ = _mg()
    model = ANFIS(4, 2, 1, dtype=torch.float64).initialize(x)
    before = rmse(model(x), y)
    model.fit(
        x, y, epochs=150, method="backprop", optimizer=torch.optim.Adam(model.parameters(), 0.01)
    )
    assert rmse(model(x), y) < 0.5 * before


def test_jang_step_rule_adapts_step_size():
    p = torch.nn.Parameter(torch.zeros(3))
    rule = JangStepRule([p], step_size=1.0)
    for error in (5, 4, 3, 2, 1):  # four decreases in a row
        rule.observe(error)
    assert rule.param_groups[0]["lr"] == pytest.approx(1.1)
    for error in (2, 1, 2, 1, 2):  # up, down, up, down
        rule.observe(error)
    assert rule.param_groups[0]["lr"] == pytest.approx(1.1 * 0.9)
    p.grad = torch.tensor([3.0, 0.0, 4.0])
    rule.step()
    torch.testing.assert_close(p.detach(), -0.99 * torch.tensor([0.6, 0.0, 0.8]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    "config",
    [
        dict(membership="bell", n_terms=(2, 3)),
        dict(membership="trapezoidal", n_terms=2, order=0, t_norm="min"),
        dict(membership="gaussian", rules="scatter", n_rules=4),
    ],
)
def test_rules_text_round_trip(config, dtype):
    x = torch.rand(120, 2, dtype=dtype) * 2 - 1
    y = torch.stack([x[:, 0].sin(), x.sum(1)], 1)
    model = ANFIS(2, out_features=2, dtype=dtype, **config).initialize(x, y)
    text = model.rules_text(input_names=["speed", "x(t-6)"], output_names=["u", "v"], labels=3)
    assert text.startswith("# torchfuzzy ANFIS inputs=speed,x(t-6) outputs=u,v")
    rebuilt = from_rules_text(text, dtype=dtype)
    assert rebuilt.n_rules == model.n_rules and rebuilt.order == model.order
    torch.testing.assert_close(rebuilt(x), model(x), rtol=1e-5, atol=1e-6)
    assert rebuilt.term_names is not None
    assert rebuilt.rules_text(["speed", "x(t-6)"], ["u", "v"]) == text


def test_rules_read_well_and_prune():
    model = ANFIS(2, 2, 1)
    axis = torch.linspace(-1, 1, 10)
    x = torch.cartesian_prod(axis, axis)
    model.initialize(x, x[:, :1])
    text = model.rules_text(labels=["low", "high"], precision=2)
    # each term once, input by input, and the rules name them
    assert "\nTERM x1 low: bell(a=1.00, b=2.00, c=-1.00)\nTERM x1 high: bell(" in text
    assert text.count("TERM ") == 4
    assert "R1: IF x1 is low AND x2 is low THEN y1 = " in text and "*x1 + " in text
    far = torch.full((20, 2), 0.9)
    kept = model.rules(x=far, min_firing=0.2)
    assert [r.name for r in kept] == ["R4"]


def test_bad_configuration_and_input():
    with pytest.raises(ValueError, match="unknown membership function 'cone'"):
        ANFIS(2, 2, membership="cone")
    with pytest.raises(ValueError, match="n_rules is set by n_terms"):
        ANFIS(2, 2, n_rules=4)
    with pytest.raises(ValueError, match="rules='scatter' needs n_rules"):
        ANFIS(2, rules="scatter")
    with pytest.raises(ValueError, match="order must be 0 or 1"):
        ANFIS(2, order=2)
    with pytest.raises(ValueError, match="n_terms must be an int or 2"):
        ANFIS(2, n_terms=(2, 2, 2))
    with pytest.raises(ValueError, match="beyond n_terms"):
        ANFIS(2, 2, rules=torch.tensor([[0, 2]]))
    model = ANFIS(2, 2, 1)
    x = torch.rand(10, 2)
    with pytest.raises(ValueError, match="x contains NaN"):
        model.fit(torch.full((10, 2), float("nan")), torch.zeros(10, 1))
    with pytest.raises(ValueError, match="both x_check and y_check"):
        model.fit(x, x[:, :1], epochs=1, x_check=x)
    with pytest.raises(ValueError, match=r"last dimension 2 \(in_features\), got shape \(10, 3\)"):
        model(torch.rand(10, 3))
    with pytest.raises(ValueError, match="unknown training method"):
        model.fit(x, x[:, :1], method="genetic")
    text = model.rules_text().replace("bell(a=", "gaussian(a=", 1)
    with pytest.raises(ValueError, match="gaussian takes parameters c, sigma"):
        from_rules_text(text)
    text = re.sub(r"bell\(a=[^)]*\)", "gaussian(c=0, sigma=1)", model.rules_text(), count=1)
    with pytest.raises(ValueError, match="must be bell"):  # one kind for the whole model
        from_rules_text(text)
    text = re.sub(r"bell\(a=[^)]*\)", "triangular(a=5, b=0, c=0)", model.rules_text(), count=1)
    with pytest.raises(ValueError, match="must be in non-decreasing order"):
        from_rules_text(text)


def test_our_mackey_glass_series_follows_jangs_file():
    # Jang's training file holds x(t-18), x(t-12), x(t-6), x(t) → x(t+6) for t = 118 … 617.
    # The series is chaotic: any other integrator or step drifts from his slowly, so the
    # stated tolerance is "the same attractor in the same phase over this window" —
    # measured: largest difference 0.053, mean 0.013, correlation 0.997 (values 0.4 … 1.3)
    series = mackey_glass_series()
    x, y = load_jang_file(DATA / "mackey_glass.trn")
    t = torch.arange(118, 618)
    ours = torch.stack([series[t - 18], series[t - 12], series[t - 6], series[t], series[t + 6]], 1)
    jang = torch.cat([x, y], 1).double()
    gap = (ours - jang).abs()
    assert float(gap.max()) < 0.06 and float(gap.mean()) < 0.015
    assert float(torch.corrcoef(torch.stack([ours[:, 4], jang[:, 4]]))[0, 1]) > 0.995
    # a slightly different delay is another trajectory altogether
    other = mackey_glass_series(tau=16.0)
    assert float((other[t] - jang[:, 3]).abs().mean()) > 0.1
