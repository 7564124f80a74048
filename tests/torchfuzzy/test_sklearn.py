"""The scikit-learn estimators, HTSK on wide tables, and training that never diverges."""

import math
import warnings

import numpy as np
import pytest
import torch
from sklearn.base import clone
from sklearn.datasets import load_diabetes, load_iris, make_gaussian_quantiles, make_regression
from sklearn.linear_model import Ridge
from sklearn.model_selection import GridSearchCV, cross_val_score, train_test_split
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils.estimator_checks import check_estimator

from tests.test_docs import doc_block
from torchfuzzy import ANFIS, TSK, fit_minibatch, from_rules_text
from torchfuzzy.datasets import sinc_2d
from torchfuzzy.rbf import least_squares
from torchfuzzy.sklearn import ANFISClassifier, ANFISRegressor, TSKClassifier, TSKRegressor

# Mini-batch training on stochastic splits cannot make a sample of weight 2 the same as two
# copies of it: the copies are two draws in an epoch's shuffle, and may fall on both sides
# of the validation split.  Weights do scale each sample's loss (tested below).
EXPECTED_FAILURES = {
    "check_sample_weight_equivalence_on_dense_data": (
        "stochastic mini-batches and a random validation split: a repeated sample is not the "
        "same as a weighted one"
    ),
}


@pytest.mark.parametrize(
    "estimator",
    # a few epochs: the checks exercise the API (the defaults' accuracy is measured by
    # benchmarks/tabular.py); random_state set, so that the determinism checks run too
    [
        TSKRegressor(max_epochs=20, random_state=0),
        TSKClassifier(max_epochs=20, random_state=0),
        ANFISRegressor(max_epochs=20, random_state=0),
        ANFISClassifier(max_epochs=20, random_state=0),
    ],
    ids=lambda e: type(e).__name__,
)
def test_check_estimator(estimator):
    results = check_estimator(estimator, expected_failed_checks=EXPECTED_FAILURES, on_fail=None)
    failed = [r for r in results if r["status"] == "failed"]
    assert not failed, [(r["check_name"], str(r["exception"])[:300]) for r in failed]
    skipped = {r["check_name"] for r in results if r["status"] == "skipped"}
    # the array-API check needs SCIPY_ARRAY_API; every other check ran
    assert skipped <= {"check_array_api_input"}, skipped


def _diabetes(seed):
    x, y = load_diabetes(return_X_y=True)
    return train_test_split(x, y, test_size=0.25, random_state=seed)


def _rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def test_pipeline_search_and_cross_validation_work():
    x, y = load_iris(return_X_y=True)
    model = make_pipeline(StandardScaler(), TSKClassifier(n_rules=4, random_state=0))
    scores = cross_val_score(model, x, y, cv=3)
    assert scores.mean() > 0.85
    search = GridSearchCV(
        TSKClassifier(max_epochs=30, random_state=0), {"n_rules": [2, 4]}, cv=2
    ).fit(x, y)
    assert search.best_params_["n_rules"] in (2, 4)
    copy = clone(TSKRegressor(n_rules=7))
    assert copy.get_params()["n_rules"] == 7 and not hasattr(copy, "module_")


def test_module_is_in_the_users_units_and_rules_read_back_with_feature_names():
    x, y = load_diabetes(return_X_y=True, as_frame=True)
    model = TSKRegressor(n_rules=5, max_epochs=50, random_state=0).fit(x, y)
    # the internal standardisation is folded into the module: it takes the raw table
    raw = torch.tensor(x.to_numpy(), dtype=torch.float64)
    np.testing.assert_allclose(model.module_(raw)[:, 0].detach().numpy(), model.predict(x))
    text = model.rules_text()
    assert text.startswith("# torchfuzzy TSK inputs=age,sex,bmi,bp,s1,s2,s3,s4,s5,s6 outputs=y")
    assert text.count("\nR") == 5 and "bmi is gaussian(" in text
    rebuilt = from_rules_text(text, dtype=torch.float64)
    assert isinstance(rebuilt, TSK) and rebuilt.firing == "product"
    np.testing.assert_allclose(rebuilt(raw)[:, 0].detach().numpy(), model.predict(x), rtol=1e-9)
    fis = model.module_.to_fis(list(x.columns))
    np.testing.assert_allclose(fis(raw)[:, 0].detach().numpy(), model.predict(x), rtol=1e-9)


def test_a_layer_normalised_tsk_refuses_to_print_rules():
    x, y = make_regression(60, 3, random_state=0)
    model = TSKRegressor(n_rules=3, layer_norm=True, max_epochs=5, random_state=0).fit(x, y)
    with pytest.raises(ValueError, match="layer_norm=True is not a rule base"):
        model.rules_text()


@pytest.mark.parametrize("layer_norm", [False, True])
def test_shifted_targets_shift_the_predictions(layer_norm):
    # the target mean is folded into module_: into every rule's constant when the firing sums
    # to 1, into the output offset when it is layer-normalised (once added to the constants,
    # where the rectified firing scaled it: diabetes RMSE 1229)
    x, y = load_diabetes(return_X_y=True)
    x = StandardScaler().fit_transform(x)
    fits = [
        TSKRegressor(n_rules=5, layer_norm=layer_norm, max_epochs=30, random_state=0).fit(x, t)
        for t in (y, y + 1000.0)
    ]
    np.testing.assert_allclose(fits[1].predict(x) - fits[0].predict(x), 1000.0, atol=1e-3)
    assert _rmse(fits[0].predict(x), y) < 1.1 * _rmse(Ridge().fit(x, y).predict(x), y)


def test_multi_output_regression_and_sample_weights():
    x, y = make_regression(200, 4, n_targets=2, random_state=1)
    model = TSKRegressor(n_rules=4, max_epochs=30, random_state=0).fit(x, y)
    assert model.predict(x).shape == (200, 2) and model.score(x, y) > 0.9
    # a weight of 0 on half the samples: the fit follows the other half's (different) law
    y_other = y.copy()
    y_other[100:] = -y_other[100:]
    weight = np.r_[np.ones(100), np.zeros(100)]
    weighted = TSKRegressor(n_rules=4, max_epochs=30, random_state=0)
    weighted.fit(x, y_other, sample_weight=weight)
    assert weighted.score(x[:100], y[:100]) > 0.9
    assert weighted.score(x[100:], y_other[100:]) < 0


@pytest.mark.parametrize("n_features", [100, 1000])
def test_htsk_fits_wide_tables_without_nan(n_features):
    x, y = make_regression(400, n_features, n_informative=10, noise=5.0, random_state=0)
    x_tr, x_te, y_tr, y_te = train_test_split(x, y, test_size=0.25, random_state=0)
    model = make_pipeline(StandardScaler(), TSKRegressor(random_state=0)).fit(x_tr, y_tr)
    prediction = model.predict(x_te)
    assert np.isfinite(prediction).all()
    assert _rmse(prediction, y_te) < 0.9 * _rmse(np.full_like(y_te, y_tr.mean()), y_te)


def test_htsk_firing_does_not_saturate_where_the_product_does():
    torch.manual_seed(0)
    x = torch.randn(256, 1000)
    firing = {}
    for kind in ("htsk", "product"):
        model = TSK(1000, 10, firing=kind).initialize(x, generator=torch.Generator().manual_seed(0))
        firing[kind] = model.normalised_firing(x)
        assert torch.isfinite(firing[kind]).all()
    # the product's log strengths differ by hundreds: (nearly) every sample is one rule's
    assert firing["product"].amax(1).median() > 0.999 and firing["product"].amax(1).min() > 0.99
    # HTSK's mean keeps every sample shared between several of the 10 rules
    assert firing["htsk"].amax(1).max() < 0.5


@pytest.mark.parametrize("firing", ["htsk", "product"])
def test_tsk_firing_equals_the_membership_layers_autograd_path(firing):
    # TSK's firing has its backward written out; ANFIS's path (log_gaussian per term, a sum
    # over the inputs) is the reference, for values and for every gradient
    generator = torch.Generator().manual_seed(3)
    x = torch.randn(40, 7, generator=generator, dtype=torch.float64)
    model = TSK(7, 5, 2, firing=firing, dtype=torch.float64).initialize(x, generator=generator)
    with torch.no_grad():  # widths of both signs, and one at zero: a spike, -inf away from its
        # centre, where autograd through the reference's square gives NaN (inf · 0) and the
        # written-out backward gives the rule's true gradient, 0
        sigma = model.membership.params["sigma"]
        sigma.mul_(torch.rand(sigma.shape, generator=generator, dtype=sigma.dtype) + 0.5)
        sigma[0, 1] = -sigma[0, 1]
        sigma[2, 3] = 0.0
    xg = x.clone().requires_grad_()
    center, width = model.membership.stacked()
    fast = model.normalised_firing(xg)
    log_w = model.membership.log_membership(xg).sum(1)  # (N, D, R) -> (N, R)
    reference = torch.softmax(log_w / 7 if firing == "htsk" else log_w, -1)
    torch.testing.assert_close(fast, reference, rtol=1e-12, atol=1e-14)
    weights = torch.randn(fast.shape, generator=generator, dtype=fast.dtype)
    wrt = [xg, center, width]
    for got, want in zip(
        torch.autograd.grad((fast * weights).sum(), wrt),
        torch.autograd.grad((reference * weights).sum(), wrt),
        strict=True,
    ):
        assert torch.isfinite(got).all()
        finite = torch.isfinite(want)
        torch.testing.assert_close(got[finite], want[finite], rtol=1e-10, atol=1e-12)


def test_a_grid_of_four_terms_on_ten_inputs_is_refused_by_its_rule_count():
    with pytest.raises(ValueError, match=r"1,048,576 rules.*rules='scatter'"):
        ANFIS(10, n_terms=4)
    with pytest.raises(ValueError, match=r"2\^30\).*1,073,741,824 rules"):
        ANFIS(30, n_terms=2)  # overflowed before
    assert ANFIS(10, n_terms=4, rules="scatter", n_rules=30).n_rules == 30


def test_least_squares_names_a_non_finite_design():
    design = torch.randn(20, 4, dtype=torch.float64)
    design[3, 2] = math.nan
    with pytest.raises(ValueError, match="design matrix contains NaN or Inf"):
        least_squares(design, torch.randn(20, 1, dtype=torch.float64))


def test_hybrid_with_adam_on_gaussian_terms_no_longer_fails_an_internal_assertion():
    # the report: ANFIS, Gaussian terms, hybrid + Adam, diabetes standardised; a width
    # trained through 0 made the least-squares design NaN and LAPACK failed an assertion
    x, y = load_diabetes(return_X_y=True)
    x = torch.tensor(StandardScaler().fit_transform(x))
    y = torch.tensor(y)[:, None]
    model = ANFIS(10, membership="gaussian", rules="scatter", n_rules=6, dtype=torch.float64)
    model.initialize(x, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        model.membership.params["sigma"][0, 0] = 0.0  # a width at exactly 0
    optimizer = torch.optim.Adam(model.premise_parameters(), lr=0.5)
    model.fit(x, y, epochs=30, optimizer=optimizer, ridge=1.0)
    assert np.isfinite(model.history_["train_rmse"]).all()
    assert torch.isfinite(model(x)).all()


def test_an_exploding_step_is_undone_not_returned():
    x, y = sinc_2d()
    model = ANFIS(2, 4, membership="gaussian", dtype=torch.float64).initialize(x, y)
    # every parameter by an absurd step: the consequents' outputs explode at once
    optimizer = torch.optim.SGD(model.parameters(), lr=1e6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(x, y, epochs=40, optimizer=optimizer, method="backprop", restore_best=True)
    history = model.history_
    assert history["undone"][-1] > 0
    final = float((model(x) - y).square().mean().sqrt())
    assert math.isfinite(final) and final <= history["train_rmse"][0] + 1e-12


def test_stopping_on_the_error_rate_keeps_the_most_accurate_epoch():
    x, y = make_gaussian_quantiles(n_samples=300, n_features=3, n_classes=3, random_state=0)
    x, y = torch.tensor(x, dtype=torch.float32), torch.tensor(y)
    model = TSK(3, 12, 3).initialize(x[:200], generator=torch.Generator().manual_seed(0))
    history = fit_minibatch(
        model, x[:200], y[:200], "cross_entropy", x[200:], y[200:], max_epochs=60,
        stop_on="error", generator=torch.Generator().manual_seed(0),
    )  # fmt: skip
    best = history["best_epoch"][0]
    errors, losses = history["val_error"], history["val_loss"]
    assert len(errors) == len(losses) and best > 0
    # the kept epoch is the most accurate one, the lowest loss among those tied
    assert errors[best] == min(errors)
    assert losses[best] == min(v for e, v in zip(errors, losses) if e == errors[best])
    with torch.no_grad():
        kept = float((model(x[200:]).argmax(-1) != y[200:]).float().mean())
    assert kept == pytest.approx(errors[best])
    with pytest.raises(ValueError, match='stop_on="error" needs loss="cross_entropy"'):
        fit_minibatch(model, x, x[:, :3], stop_on="error")
    with pytest.raises(ValueError, match="stop_on"):
        fit_minibatch(model, x, y, "cross_entropy", stop_on="accuracy")


def test_anfis_warns_when_least_squares_would_interpolate():
    x, y = load_diabetes(return_X_y=True)
    x = torch.tensor(StandardScaler().fit_transform(x))[:100]
    y = torch.tensor(y)[:100, None]
    model = ANFIS(10, n_terms=2, dtype=torch.float64).initialize(x)
    with pytest.warns(UserWarning, match="11264 consequents per output for 100 samples"):
        model.fit(x, y, epochs=1)


def test_the_readme_recipe_for_anfis_on_a_table_is_within_ten_per_cent_of_ridge():
    recipe = doc_block("anfis-table-recipe")
    ratios = []
    for seed in range(5):
        x_train, x_test, y_train, y_test = _diabetes(seed)
        scope = {"x_train": x_train, "y_train": y_train, "x_test": x_test, "seed": seed}
        exec(recipe, scope)
        ridge = make_pipeline(StandardScaler(), Ridge()).fit(x_train, y_train)
        prediction = scope["prediction"]
        assert np.isfinite(prediction).all()
        ratios.append(_rmse(prediction, y_test) / _rmse(ridge.predict(x_test), y_test))
    assert np.mean(ratios) <= 1.10, ratios


def test_the_readme_rules_example_prints_named_rules_that_read_back():
    scope = {}
    exec(doc_block("tsk-rules-example"), scope)
    text, model, x = scope["text"], scope["model"], scope["x"]
    assert text.splitlines()[1].startswith("R1: IF age is gaussian(c=")
    assert "THEN y = " in text and "*bmi + " in text
    rebuilt = scope["rebuilt"]
    prediction = rebuilt(torch.tensor(x.to_numpy(), dtype=torch.float32))[:, 0]
    np.testing.assert_allclose(prediction.detach().numpy(), model.predict(x), rtol=1e-5)


def test_bad_settings_are_named():
    x, y = make_regression(50, 3, random_state=0)
    with pytest.raises(ValueError, match="validation_fraction must lie in"):
        TSKRegressor(validation_fraction=1.5).fit(x, y)
    with pytest.raises(ValueError, match="unknown firing 'mean'"):
        TSKRegressor(firing="mean").fit(x, y)
    with pytest.raises(ValueError, match="rules must be 'scatter' or 'grid'"):
        ANFISRegressor(rules="tree").fit(x, y)
    with pytest.raises(ValueError, match="at least 2 classes"):
        TSKClassifier().fit(x, np.zeros(50))
