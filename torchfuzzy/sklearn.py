"""scikit-learn estimators over the library's fuzzy models.

- :class:`TSKRegressor`, :class:`TSKClassifier`: a first-order :class:`~torchfuzzy.tsk.TSK`
  with HTSK firing, trained by mini-batch AdamW with early stopping.
- :class:`ANFISRegressor`, :class:`ANFISClassifier`: Jang's :class:`~torchfuzzy.ANFIS`
  (clustered or grid rules, bell or Gaussian terms); the regressor learns by Jang's hybrid
  rule (ridge least squares for the consequents, gradient for the premises), the classifier
  by mini-batch cross-entropy (least squares fits squared error, not class probabilities).

Each is a real scikit-learn estimator (``Pipeline``, ``GridSearchCV``, ``clone``,
``cross_val_score``; ``check_estimator`` is a test), and its fitted torch module is
``module_``, in the user's units: ``est.module_.rules_text()``, ``to_fis()``,
``torch.jit.script``.  :meth:`rules_text` prints it with ``feature_names_in_``.

How a fit goes, and why:

1. Inputs (and regression targets) are standardised internally, so the defaults suit any
   table; after training the scaling is folded into the module's terms and consequents
   exactly (a Gaussian term on ``(x - m)/s`` is one on ``x`` with centre ``m + s c`` and
   width ``s σ``), so ``module_`` takes and gives raw values.
2. A validation split (``validation_fraction``, stratified for classes) decides early
   stopping; the parameters of the best epoch are kept: the lowest loss for regression, the
   lowest error rate (ties broken by the loss) for classification.
3. Rules are placed by k-means; every rule starts with the same linear consequent, that of
   a ridge (its penalty by leave-one-out; regression) or logistic (classification) fit.
   The normalised firing sums to 1, so the untrained model *is* that linear model, and
   since epoch 0 takes part in the early-stopping choice, training leaves it only for
   something better on the validation data.  In the runs that chose it (diabetes,
   friedman1, sinc, breast cancer, wine; 5 seeds) this start gave a lower test error than
   zero consequents (``linear_init=False``) on four of the five tables and the same on sinc.
4. Regression ends with Jang's least-squares step on all the training data (the validation
   split included), the ridge chosen by leave-one-out.
"""

from __future__ import annotations

import numpy as np
import torch
from sklearn.base import BaseEstimator, ClassifierMixin, RegressorMixin
from sklearn.linear_model import LogisticRegression, RidgeCV
from sklearn.model_selection import train_test_split
from sklearn.utils import check_random_state
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import _check_sample_weight, check_is_fitted, validate_data

from torchfuzzy._validation import check_interval
from torchfuzzy.anfis import ANFIS
from torchfuzzy.tsk import TSK, fit_minibatch

# the ridges the linear start chooses from (standardised inputs and targets)
RIDGE_ALPHAS = np.logspace(-3, 3, 13)
# a validation split needs this many samples; below it the training loss decides
MIN_SAMPLES_FOR_VALIDATION = 20
# how each membership parameter moves when an input x' = (x - m) / s is written in x
_LOCATIONS = {
    "gaussian": ("c",),
    "bell": ("c",),
    "sigmoid": ("c",),
    "triangular": ("a", "b", "c"),
    "trapezoidal": ("a", "b", "c", "d"),
}
_SCALES = {"gaussian": ("sigma",), "bell": ("a",)}
_INVERSE_SCALES = {"sigmoid": ("a",)}


class _FuzzyEstimator(BaseEstimator):
    """What the four estimators share: validation, standardisation, the split, the warm
    start, training, folding the scaling into ``module_``, prediction and rule text."""

    _task: str  # "regression" or "classification"

    # ------------------------------------------------------------------ subclass hooks
    def _make_module(self, n_features: int, n_outputs: int, n_train: int) -> ANFIS:
        raise NotImplementedError

    def _train(self, module, x_t, y_t, w_t, x_v, y_v, w_v, generator) -> int:
        """Train ``module`` in place; return the epochs it trained."""
        history = fit_minibatch(
            module,
            x_t,
            y_t,
            "mse" if self._task == "regression" else "cross_entropy",
            x_v,
            y_v,
            w_t,
            w_v,
            learning_rate=self.learning_rate,
            batch_size=self.batch_size,
            max_epochs=self.max_epochs,
            patience=self.patience,
            weight_decay=self.weight_decay,
            uniform_reg=self.uniform_reg,
            generator=generator,
            # a classifier keeps its most accurate epoch (see fit_minibatch's stop_on)
            stop_on="loss" if self._task == "regression" else "error",
        )
        self.history_ = history
        return len(history["val_loss"]) - 1

    def _init_options(self) -> dict:
        return {}

    # ------------------------------------------------------------------ fitting
    def fit(self, X, y, sample_weight=None):
        """Fit on ``X`` ``(n_samples, n_features)`` and ``y`` (``(n_samples,)`` or, for
        regression, ``(n_samples, n_outputs)``), optionally weighting each sample's loss."""
        regression = self._task == "regression"
        X, y = validate_data(
            self,
            X,
            y,
            dtype=np.float64,
            multi_output=regression,
            y_numeric=regression,
            ensure_min_samples=2,
        )
        weight = _check_sample_weight(sample_weight, X, dtype=np.float64)
        if regression:
            self._y_1d = y.ndim == 1
            targets = y.reshape(len(y), -1).astype(np.float64)
            self.n_outputs_ = targets.shape[1]
            y_mean = np.average(targets, axis=0, weights=weight)
            y_std = targets.std(0)
            y_std[y_std == 0] = 1.0
            targets = (targets - y_mean) / y_std
        else:
            check_classification_targets(y)
            self.classes_, targets = np.unique(y, return_inverse=True)
            if len(self.classes_) < 2:
                raise ValueError(
                    f"{type(self).__name__} needs samples of at least 2 classes; y holds 1 "
                    f"class ({self.classes_[0]!r})"
                )
            y_mean = y_std = None
        x_mean, x_std = X.mean(0), X.std(0)
        x_std[x_std == 0] = 1.0
        xs = (X - x_mean) / x_std

        rng = check_random_state(self.random_state)
        seed = int(rng.randint(np.iinfo(np.int32).max))
        train, val = self._split(targets, weight, seed, regression)
        generator = torch.Generator().manual_seed(seed)
        device = torch.device(self.device)

        def tensor(a, dtype=torch.float32):
            return torch.tensor(np.ascontiguousarray(a), dtype=dtype, device=device)

        label_dtype = torch.float32 if regression else torch.long
        x_t, y_t, w_t = (
            tensor(xs[train]),
            tensor(targets[train], label_dtype),
            tensor(weight[train]),
        )
        if val is None:
            x_v = y_v = w_v = None
        else:
            x_v, y_v, w_v = tensor(xs[val]), tensor(targets[val], label_dtype), tensor(weight[val])
        n_outputs = self.n_outputs_ if regression else len(self.classes_)
        distinct = len(np.unique(xs[train], axis=0))
        module = self._make_module(X.shape[1], n_outputs, distinct).to(device)
        module.initialize(x_t, method=self.init, generator=generator, **self._init_options())
        if self.linear_init and module.order == 1 and getattr(module, "norm", None) is None:
            coefficients, constants = self._linear_start(xs[train], targets[train], weight[train])
            module.set_linear(tensor(coefficients), tensor(constants))
        self.n_iter_ = self._train(module, x_t, y_t, w_t, x_v, y_v, w_v, generator)
        module = module.double().eval()
        if regression:
            _final_least_squares(module, xs, targets, weight)
        _fold_scaling(module, x_mean, x_std, y_mean, y_std)
        self.module_ = module
        return self

    def _split(self, targets, weight, seed, regression):
        """Indices of the training and validation samples (None: no validation split)."""
        n = len(targets)
        every = np.arange(n)
        fraction = check_interval(self.validation_fraction, "[0, 1)", "validation_fraction")
        if fraction == 0 or n < MIN_SAMPLES_FOR_VALIDATION:
            return every, None
        stratify = None
        if not regression:
            counts = np.bincount(targets)
            if counts.min() < 2 or round(n * fraction) < len(counts):
                return every, None  # too few samples of a class to hold some out
            stratify = targets
        train, val = train_test_split(
            every, test_size=fraction, random_state=seed, stratify=stratify
        )
        if weight[train].sum() <= 0 or weight[val].sum() <= 0:
            return every, None
        return np.sort(train), np.sort(val)

    def _linear_start(self, x, targets, weight):
        """The linear model every rule starts from: ``(O, D)`` coefficients, ``(O,)``
        constants, on standardised inputs (and targets)."""
        if self._task == "regression":
            # the ridge chosen by leave-one-out (closed form): with more features than
            # samples a fixed one leaves the start nearly interpolating
            fit = RidgeCV(alphas=RIDGE_ALPHAS).fit(x, targets, sample_weight=weight)
            return fit.coef_.reshape(targets.shape[1], -1), np.atleast_1d(fit.intercept_)
        fit = LogisticRegression(max_iter=1000).fit(x, targets, sample_weight=weight)
        coef, intercept = fit.coef_, fit.intercept_
        if coef.shape[0] == 1:  # binary: one logit difference, split over two outputs
            coef = np.vstack([-coef / 2, coef / 2])
            intercept = np.array([-intercept[0] / 2, intercept[0] / 2])
        return coef, intercept

    # ------------------------------------------------------------------ prediction
    def _outputs(self, X) -> np.ndarray:
        check_is_fitted(self, "module_")
        X = validate_data(self, X, reset=False, dtype=np.float64)
        param = next(self.module_.parameters())
        x = torch.tensor(np.ascontiguousarray(X), dtype=torch.float64, device=param.device)
        with torch.no_grad():
            return self.module_(x).cpu().numpy()

    def rules_text(
        self,
        input_names=None,
        precision: int | None = None,
        X=None,
        min_firing: float = 0.0,
    ) -> str:
        """The fitted rules in the rule language :func:`~torchfuzzy.from_rules_text` reads
        back (to the same predictions), inputs named ``input_names`` — by default
        ``feature_names_in_``, or ``x1 …`` without them (an estimator at the end of a
        ``Pipeline`` sees the previous step's columns: pass the table's, e.g.
        ``pipe[-1].rules_text(X.columns)``, or ``pipe.set_output(transform="pandas")``);
        with ``X``, each rule's mean firing on it, and rules firing less than
        ``min_firing`` left out."""
        check_is_fitted(self, "module_")
        names = input_names if input_names is not None else getattr(self, "feature_names_in_", None)
        inputs = [_identifier(n) for n in names] if names is not None else None
        if inputs is not None and len(inputs) != self.n_features_in_:
            raise ValueError(
                f"input_names must name the {self.n_features_in_} features, got {len(inputs)}"
            )
        if self._task == "regression":
            count = self.n_outputs_
            outputs = ["y"] if count == 1 else [f"y{k + 1}" for k in range(count)]
        else:
            outputs = [_identifier(f"logit_{c}") for c in self.classes_]
        x = None
        if X is not None:
            X = validate_data(self, X, reset=False, dtype=np.float64)
            device = next(self.module_.parameters()).device
            x = torch.tensor(X, dtype=torch.float64, device=device)
        return self.module_.rules_text(
            inputs, outputs, precision=precision, x=x, min_firing=min_firing
        )

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.non_deterministic = self.random_state is None
        return tags


class _RegressorPredict:
    def predict(self, X):
        """Predicted targets, ``(n_samples,)`` (or ``(n_samples, n_outputs)``)."""
        out = self._outputs(X)
        return out[:, 0] if self._y_1d else out

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        return tags


class _ClassifierPredict:
    def predict_proba(self, X):
        """Class probabilities ``(n_samples, n_classes)``, the softmax of the outputs, in
        the order of ``classes_``."""
        logits = torch.from_numpy(self._outputs(X))
        return logits.softmax(-1).numpy()

    def predict_log_proba(self, X):
        return torch.from_numpy(self._outputs(X)).log_softmax(-1).numpy()

    def predict(self, X):
        """The most probable class of each sample."""
        outputs = self._outputs(X)  # checks that the estimator is fitted first
        return self.classes_[outputs.argmax(1)]


class _TSKEstimator(_FuzzyEstimator):
    """Parameters of :class:`TSKRegressor` and :class:`TSKClassifier`.

    Args:
        n_rules: rules (at most the distinct training samples).
        order: consequent order, 1 or 0.
        firing: ``"htsk"`` (mean of log memberships, for any number of features) or
            ``"product"``.
        sigma: every term's initial width on the standardised inputs.  1.5, not PyTSK's 1:
            wider terms start every rule nearer the shared linear model, which the noisy
            tables asked for (diabetes RMSE 54.78 → 54.47, friedman1 1.104 → 1.082 over 5
            seeds) at a cost on the noiseless two-input sinc (0.096 → 0.114); over the
            twelve tables of ``benchmarks/tabular.py --more`` it scored better on five
            (diabetes, friedman1, friedman2, make_regression, make_classification) and
            lower on seven (sinc, friedman3, and five class tables by at most 0.009 of
            accuracy, wine the most) — the price of the noisy tables, where 1 lost to
            PyTSK's 10-rule setting.
        layer_norm: layer-normalise the firing levels (then the model prints no rules).
        drop_rule: DropRule probability while training.
        uniform_reg: weight of the uniform regularisation of rule usage.
        init: rule placement, ``"kmeans"``, ``"fcm"``, ``"subtractive"`` or ``"samples"``.
        linear_init: start every rule from the ridge / logistic fit (see the module notes).
        learning_rate, batch_size, weight_decay: AdamW on mini-batches.
        max_epochs, patience, validation_fraction: early stopping (in epochs; a small table
            makes one or two mini-batches an epoch, and 40 of them proved too few: patience 80
            gave lower errors on the small tables and cost the larger ones nothing).
        random_state: seeds the split, the clustering, the shuffles and DropRule.
        device: where the module trains and predicts (``"cpu"``, ``"cuda"``).
    """

    def __init__(
        self,
        n_rules=30,
        order=1,
        firing="htsk",
        sigma=1.5,
        layer_norm=False,
        drop_rule=0.0,
        uniform_reg=0.0,
        init="kmeans",
        linear_init=True,
        learning_rate=0.01,
        batch_size=64,
        max_epochs=600,
        patience=80,
        validation_fraction=0.2,
        weight_decay=0.0,
        random_state=None,
        device="cpu",
    ):
        self.n_rules = n_rules
        self.order = order
        self.firing = firing
        self.sigma = sigma
        self.layer_norm = layer_norm
        self.drop_rule = drop_rule
        self.uniform_reg = uniform_reg
        self.init = init
        self.linear_init = linear_init
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.validation_fraction = validation_fraction
        self.weight_decay = weight_decay
        self.random_state = random_state
        self.device = device

    def _init_options(self) -> dict:
        return {"sigma": self.sigma}

    def _make_module(self, n_features, n_outputs, n_train):
        return TSK(
            n_features,
            min(self.n_rules, n_train),
            n_outputs,
            order=self.order,
            firing=self.firing,
            layer_norm=self.layer_norm,
            drop_rule=self.drop_rule,
        )


class TSKRegressor(_RegressorPredict, RegressorMixin, _TSKEstimator):
    """First-order TSK fuzzy regression (HTSK firing, mini-batch training).

    Example:
        >>> from sklearn.datasets import load_diabetes
        >>> from sklearn.pipeline import make_pipeline
        >>> from sklearn.preprocessing import StandardScaler
        >>> X, y = load_diabetes(return_X_y=True, as_frame=True)
        >>> model = make_pipeline(StandardScaler(), TSKRegressor(random_state=0)).fit(X, y)
        >>> round(model.score(X, y), 2) > 0.5
        True
    """

    _task = "regression"
    __doc__ += _TSKEstimator.__doc__.split("\n", 1)[1]


class TSKClassifier(_ClassifierPredict, ClassifierMixin, _TSKEstimator):
    """First-order TSK fuzzy classification: one logit per class, cross-entropy.

    Its defaults differ from the regressor's, each for what the class tables asked: DropRule
    0.5 (MBGD-RDA's value), full batches up to 256 samples, a learning rate of 0.05 and
    patience 40; early stopping keeps the most accurate validation epoch.  A first-order
    rule base of 30 rules has more consequent parameters than a small table has samples,
    and with the regressor's settings it overfitted the tables whose classes are shells or
    balls (``make_gaussian_quantiles`` with 5 features: 0.723, now 0.817;
    ``make_hastie_10_2``: 0.810, now 0.891; 5 seeds), where PyTSK's layer-normalised
    setting reaches 0.805 and 0.835.  DropRule's noisier steps need more of them, and on
    such tables a step costs its kernel launches rather than its arithmetic, so larger
    batches at a larger rate made the fits faster than before (hastie 1.3 → 0.8 s).
    """

    _task = "classification"
    __doc__ += "\n" + _TSKEstimator.__doc__.split("\n", 1)[1]

    def __init__(
        self,
        n_rules=30,
        order=1,
        firing="htsk",
        sigma=1.5,
        layer_norm=False,
        drop_rule=0.5,
        uniform_reg=0.0,
        init="kmeans",
        linear_init=True,
        learning_rate=0.05,
        batch_size=256,
        max_epochs=600,
        patience=40,
        validation_fraction=0.2,
        weight_decay=0.0,
        random_state=None,
        device="cpu",
    ):
        super().__init__(
            n_rules=n_rules,
            order=order,
            firing=firing,
            sigma=sigma,
            layer_norm=layer_norm,
            drop_rule=drop_rule,
            uniform_reg=uniform_reg,
            init=init,
            linear_init=linear_init,
            learning_rate=learning_rate,
            batch_size=batch_size,
            max_epochs=max_epochs,
            patience=patience,
            validation_fraction=validation_fraction,
            weight_decay=weight_decay,
            random_state=random_state,
            device=device,
        )


class _ANFISEstimator(_FuzzyEstimator):
    """Parameters of :class:`ANFISRegressor` and :class:`ANFISClassifier`.

    Args:
        n_rules: rules of the clustered partition (``rules="scatter"``).
        rules: ``"scatter"`` (rules placed by clustering, for any number of features) or
            ``"grid"`` (every combination of ``n_terms`` terms per feature: refused beyond
            ``ANFIS``'s rule budget).
        n_terms: terms per feature of a grid.
        membership: ``"gaussian"`` or Jang's ``"bell"`` (or ``"triangular"``,
            ``"trapezoidal"``, ``"sigmoid"``).
        ridge: the ridge of the hybrid rule's least squares (on standardised data).  The
            defaults (5 rules, ridge 10) were chosen on diabetes, where 10 rules or ridge 1
            let the least squares of 10 features × 10 rules overfit 265 samples (test RMSE
            64 against Ridge's 54.7; these defaults: 57.7).
        init, linear_init, learning_rate, batch_size, max_epochs, patience,
        validation_fraction, weight_decay, uniform_reg, random_state, device: as for
            :class:`TSKRegressor` (``batch_size``, ``weight_decay`` and ``uniform_reg``
            serve the classifier's mini-batches; the hybrid regressor steps on the whole
            training set each epoch with AdamW at ``learning_rate``).
    """

    def __init__(
        self,
        n_rules=5,
        rules="scatter",
        n_terms=2,
        membership="gaussian",
        ridge=10.0,
        init=None,
        linear_init=True,
        learning_rate=0.01,
        batch_size=64,
        max_epochs=300,
        patience=40,
        validation_fraction=0.2,
        weight_decay=0.0,
        uniform_reg=0.0,
        random_state=None,
        device="cpu",
    ):
        self.n_rules = n_rules
        self.rules = rules
        self.n_terms = n_terms
        self.membership = membership
        self.ridge = ridge
        self.init = init
        self.linear_init = linear_init
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.validation_fraction = validation_fraction
        self.weight_decay = weight_decay
        self.uniform_reg = uniform_reg
        self.random_state = random_state
        self.device = device

    def _make_module(self, n_features, n_outputs, n_train):
        if self.rules not in ("scatter", "grid"):
            raise ValueError(f"rules must be 'scatter' or 'grid', got {self.rules!r}")
        scatter = self.rules == "scatter"
        return ANFIS(
            n_features,
            n_terms=self.n_terms,
            out_features=n_outputs,
            membership=self.membership,
            rules=self.rules,
            n_rules=min(self.n_rules, n_train) if scatter else None,
        )


class ANFISRegressor(_RegressorPredict, RegressorMixin, _ANFISEstimator):
    """Jang's ANFIS as a regressor, trained by the hybrid rule with early stopping: each
    epoch the consequents are solved by ridge least squares and the premises take an AdamW
    step; the epoch with the lowest validation error is kept (Jang's own choice of model).
    """

    _task = "regression"
    __doc__ += "\n" + _ANFISEstimator.__doc__.split("\n", 1)[1]

    def _train(self, module, x_t, y_t, w_t, x_v, y_v, w_v, generator) -> int:
        optimizer = torch.optim.AdamW(module.premise_parameters(), lr=self.learning_rate)
        module.fit(
            x_t,
            y_t,
            epochs=self.max_epochs,
            optimizer=optimizer,
            ridge=self.ridge,
            x_check=x_v,
            y_check=y_v,
            sample_weight=w_t,
            restore_best=True,
            patience=self.patience or None,
        )
        self.history_ = module.history_
        return len(module.history_["train_rmse"]) - 1


class ANFISClassifier(_ClassifierPredict, ClassifierMixin, _ANFISEstimator):
    """Jang's ANFIS as a classifier: one logit per class, mini-batch cross-entropy."""

    _task = "classification"
    __doc__ += "\n" + _ANFISEstimator.__doc__.split("\n", 1)[1]


@torch.no_grad()
def _final_least_squares(module: ANFIS, x: np.ndarray, y: np.ndarray, weight: np.ndarray) -> None:
    """Jang's last hybrid step on every training sample, the validation split's too: the
    premises fixed, the consequents by ridge least squares with the ridge chosen by
    leave-one-out.  Measured on diabetes, friedman1 and sinc (5 seeds), it lowered the test
    RMSE of friedman1 (1.130 → 1.105) and sinc (0.106 → 0.098) and left diabetes as it was."""
    xt = torch.tensor(x, dtype=torch.float64, device=module.consequent.constants.device)
    design = module.consequent.design_matrix(xt, module.normalised_firing(xt)).cpu().numpy()
    # a normalised firing sums to 1, so the design spans the intercept; a layer-normalised
    # one does not, and its model's output_offset is the intercept
    offset = getattr(module, "output_offset", None)
    fit = RidgeCV(alphas=RIDGE_ALPHAS, fit_intercept=offset is not None)
    fit.fit(design, y, sample_weight=weight)
    theta = np.asarray(fit.coef_).reshape(y.shape[1], -1).T  # (K, O)
    module.consequent.set_theta(torch.tensor(theta).to(module.consequent.constants))
    if offset is not None:
        offset.copy_(torch.as_tensor(np.atleast_1d(fit.intercept_)).to(offset))


@torch.no_grad()
def _fold_scaling(module: ANFIS, x_mean, x_std, y_mean, y_std) -> None:
    """Rewrite ``module`` trained on ``(x - x_mean) / x_std`` (and targets
    ``(y - y_mean) / y_std``) to take ``x`` and give ``y``: exactly the same function."""
    ref = module.consequent.constants
    m = torch.as_tensor(x_mean, dtype=ref.dtype, device=ref.device)  # (D,)
    s = torch.as_tensor(x_std, dtype=ref.dtype, device=ref.device)  # (D,)
    layer = module.membership
    kind = layer.kind_name
    for name, param in layer.params.items():
        if name in _LOCATIONS.get(kind, ()):
            param.mul_(s[:, None]).add_(m[:, None])
        elif name in _SCALES.get(kind, ()):
            param.mul_(s[:, None])
        elif name in _INVERSE_SCALES.get(kind, ()):
            param.div_(s[:, None])
    consequent = module.consequent
    if consequent.coefficients is not None:
        k = consequent.coefficients  # (R, O, D)
        k.div_(s)
        consequent.constants.sub_((k * m).sum(-1))
    if y_mean is not None:
        ym = torch.as_tensor(y_mean, dtype=ref.dtype, device=ref.device)  # (O,)
        ys = torch.as_tensor(y_std, dtype=ref.dtype, device=ref.device)
        if consequent.coefficients is not None:
            consequent.coefficients.mul_(ys[:, None])
        offset = getattr(module, "output_offset", None)
        if offset is None:  # the firing sums to 1: the mean goes into every rule's constant
            consequent.constants.mul_(ys).add_(ym)
        else:
            consequent.constants.mul_(ys)
            offset.mul_(ys).add_(ym)


def _identifier(name) -> str:
    """A feature name as the rule language writes an input: letters, digits and ``_``."""
    text = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in str(name))
    return text if text and not text[0].isdigit() else f"x_{text}"
