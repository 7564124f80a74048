"""The fuzzy estimators on tables, against scikit-learn's and the fuzzy peers' models.

python benchmarks/tabular.py [--quick] [--seeds 5] [--tables diabetes,wine,...] [--more]
    [--models tsk,pytsk_htsk10,...]

Each table is split 75/25 (stratified for classes) by seeds 0…S-1, and every model is
fitted as a new user would: inputs standardised on the training split (``StandardScaler``),
the model's defaults, the same splits for every model.  Rows:

- ours: ``TSKRegressor``/``TSKClassifier``, ``ANFISRegressor``/``ANFISClassifier``;
- scikit-learn: Ridge / LogisticRegression, GradientBoosting, an MLP;
- PyTSK (``scikit-pytsk``) where installed, in three settings: its quickstart's (HTSK
  firing, layer norm and ReLU, 30 rules) and plain HTSK with 30 and with 10 rules, all with
  AdamW at 0.01, its full batches of 512, 300 epochs and early stopping with patience 40 on
  20 % of the training data, targets standardised for regression;
- xanfis's ``AnfisRegressor``/``AnfisClassifier`` where installed (defaults; targets
  standardised for regression).

Prints one line per table and model, then one JSON object: every cell's test metric (RMSE
for regression, accuracy for classes) as mean and std over the seeds and its mean fit
seconds, and ``vs_pytsk``: for each table our TSK's metric beside the best of the three
PyTSK settings, our fit time over that setting's, and over the fastest setting's.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import argparse
import copy
import json
import statistics
import time
import warnings

import numpy as np
import torch
from sklearn.datasets import load_breast_cancer, load_diabetes, load_wine, make_friedman1
from sklearn.ensemble import GradientBoostingClassifier, GradientBoostingRegressor
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.model_selection import train_test_split
from sklearn.neural_network import MLPClassifier, MLPRegressor
from sklearn.preprocessing import StandardScaler

from torchfuzzy.datasets import sinc_2d
from torchfuzzy.sklearn import ANFISClassifier, ANFISRegressor, TSKClassifier, TSKRegressor


def tables() -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    x_sinc, y_sinc = sinc_2d()  # Jang's example 1: the 11 × 11 grid on [-10, 10]²
    return {
        "diabetes": (*load_diabetes(return_X_y=True), "regression"),
        "friedman1": (*make_friedman1(2000, noise=1.0, random_state=0), "regression"),
        "sinc": (x_sinc.numpy(), y_sinc.numpy().ravel(), "regression"),
        "breast_cancer": (*load_breast_cancer(return_X_y=True), "classification"),
        "wine": (*load_wine(return_X_y=True), "classification"),
    }


def more_tables() -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    """Twelve more tables (``--more``).  The regressors' defaults were chosen on the five of
    :func:`tables`; the classifier's were revised on ``hastie`` and ``quantiles`` (classes
    that are shells or balls, where the former defaults overfitted), after all twelve had
    been measured."""
    from sklearn.datasets import (
        load_digits,
        load_iris,
        make_circles,
        make_classification,
        make_friedman2,
        make_friedman3,
        make_gaussian_quantiles,
        make_hastie_10_2,
        make_moons,
        make_regression,
        make_sparse_uncorrelated,
    )

    regression = make_regression(500, 20, n_informative=10, noise=10.0, random_state=0)
    classes = make_classification(1000, 20, n_informative=8, random_state=0)
    return {
        "friedman2": (*make_friedman2(1000, noise=10.0, random_state=0), "regression"),
        "friedman3": (*make_friedman3(1000, noise=0.1, random_state=0), "regression"),
        "make_regression": (*regression, "regression"),
        "iris": (*load_iris(return_X_y=True), "classification"),
        "digits": (*load_digits(return_X_y=True), "classification"),
        "make_classification": (*classes, "classification"),
        "moons": (*make_moons(500, noise=0.3, random_state=0), "classification"),
        "sparse_uncorrelated": (*make_sparse_uncorrelated(500, 10, random_state=1), "regression"),
        "friedman1_wide": (
            *make_friedman1(500, n_features=20, noise=3.0, random_state=1),
            "regression",
        ),
        "circles": (*make_circles(600, noise=0.15, factor=0.5, random_state=1), "classification"),
        "hastie": (*make_hastie_10_2(1000, random_state=1), "classification"),
        "quantiles": (
            *make_gaussian_quantiles(n_samples=600, n_features=5, n_classes=3, random_state=1),
            "classification",
        ),
    }


def ours(task: str, seed: int) -> dict:
    if task == "regression":
        return {"tsk": TSKRegressor(random_state=seed), "anfis": ANFISRegressor(random_state=seed)}
    return {"tsk": TSKClassifier(random_state=seed), "anfis": ANFISClassifier(random_state=seed)}


def scikit_learn(task: str, seed: int) -> dict:
    if task == "regression":
        return {
            "ridge": Ridge(),
            "gradient_boosting": GradientBoostingRegressor(random_state=seed),
            "mlp": MLPRegressor(max_iter=2000, early_stopping=True, random_state=seed),
        }
    return {
        "logistic": LogisticRegression(max_iter=1000),
        "gradient_boosting": GradientBoostingClassifier(random_state=seed),
        "mlp": MLPClassifier(max_iter=2000, early_stopping=True, random_state=seed),
    }


class PyTSK:
    """PyTSK's gradient-descent TSK (``pytsk.gradient_descent``) as its quickstart trains
    it, wrapped as fit/predict (for regression inside :class:`StandardisedTargets`)."""

    def __init__(self, task: str, seed: int, n_rule: int, layer_norm: bool) -> None:
        self.task, self.seed, self.n_rule, self.layer_norm = task, seed, n_rule, layer_norm

    def fit(self, x, y):
        from pytsk.gradient_descent.antecedent import AntecedentGMF, antecedent_init_center
        from pytsk.gradient_descent.callbacks import Callback
        from pytsk.gradient_descent.training import Wrapper
        from pytsk.gradient_descent.tsk import TSK

        torch.manual_seed(self.seed)
        np.random.seed(self.seed)  # noqa: NPY002 (PyTSK's k-means draws from the global stream)
        regression = self.task == "regression"
        if not regression:
            self.classes, y = np.unique(y, return_inverse=True)
        x_t, x_v, y_t, y_v = train_test_split(x, y, test_size=0.2, random_state=self.seed)
        out = 1 if regression else len(self.classes)
        centers = antecedent_init_center(x_t, y_t, n_rule=self.n_rule)
        gmf = AntecedentGMF(x.shape[1], self.n_rule, high_dim=True, init_center=centers)
        if self.layer_norm:
            gmf = torch.nn.Sequential(gmf, torch.nn.LayerNorm(self.n_rule), torch.nn.ReLU())
        model = TSK(x.shape[1], out, self.n_rule, gmf, order=1, precons=None)
        premise = [p for n, p in model.named_parameters() if "center" in n or "sigma" in n]
        others = [p for n, p in model.named_parameters() if not ("center" in n or "sigma" in n)]
        optimizer = torch.optim.AdamW(
            [{"params": premise, "weight_decay": 0}, {"params": others, "weight_decay": 1e-8}],
            lr=0.01,
        )

        class EarlyStopping(Callback):  # the best validation epoch, patience 40
            best, state, wait = None, None, 0

            def on_epoch_end(self, wrapper):
                p = wrapper.predict(x_v)
                score = (
                    np.mean((p.ravel() - y_v) ** 2) if regression else -np.mean(p.argmax(1) == y_v)
                )
                if self.best is None or score < self.best:
                    self.best, self.wait = score, 0
                    self.state = copy.deepcopy(wrapper.model.state_dict())
                else:
                    self.wait += 1
                    wrapper.stop_training = self.wait >= 40

        stop = EarlyStopping()
        loss = torch.nn.MSELoss() if regression else torch.nn.CrossEntropyLoss()
        self.wrapper = Wrapper(
            model,
            optimizer,
            loss,
            epochs=300,
            callbacks=[stop],
            label_type="r" if regression else "c",
        )
        self.wrapper.fit(x_t, y_t.reshape(-1, 1) if regression else y_t)
        model.load_state_dict(stop.state)
        return self

    def predict(self, x):
        p = self.wrapper.predict(x)
        return p.ravel() if self.task == "regression" else self.classes[p.argmax(1)]


class StandardisedTargets:
    """Fit ``model`` to standardised targets and predict in the original units (what
    scikit-learn's TransformedTargetRegressor does, without cloning: neither PyTSK's wrapper
    nor xanfis's regressor can be cloned)."""

    def __init__(self, model) -> None:
        self.model = model

    def fit(self, x, y):
        self.mean, self.std = y.mean(), y.std()
        self.model.fit(x, (y - self.mean) / self.std)
        return self

    def predict(self, x):
        return np.ravel(self.model.predict(x)) * self.std + self.mean


PYTSK_SETTINGS = (
    ("pytsk_quickstart", 30, True),
    ("pytsk_htsk30", 30, False),
    ("pytsk_htsk10", 10, False),
)


def peers(task: str, seed: int) -> dict:
    models = {}
    try:
        import pytsk  # noqa: F401

        for name, n_rule, layer_norm in PYTSK_SETTINGS:
            model = PyTSK(task, seed, n_rule, layer_norm)
            models[name] = StandardisedTargets(model) if task == "regression" else model
    except ImportError:
        pass
    try:
        import xanfis

        if task == "regression":  # xanfis fits raw targets: standardised, as for PyTSK
            models["xanfis"] = StandardisedTargets(xanfis.AnfisRegressor(seed=seed, verbose=False))
        else:
            models["xanfis"] = xanfis.AnfisClassifier(seed=seed, verbose=False)
    except ImportError:
        pass
    return models


def metric(task: str, y, prediction) -> float:
    if task == "regression":
        return float(np.sqrt(np.mean((np.ravel(prediction) - y) ** 2)))
    return float(np.mean(np.ravel(prediction) == y))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="diabetes and wine, one seed")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--tables", default=None, help="comma-separated table names")
    parser.add_argument("--more", action="store_true", help="twelve more tables (more_tables)")
    parser.add_argument("--models", default=None, help="comma-separated model names")
    args = parser.parse_args()
    chosen = {**tables(), **(more_tables() if args.more else {})}
    names = args.tables.split(",") if args.tables else list(chosen)
    if args.quick:
        names, args.seeds = [n for n in names if n in ("diabetes", "wine")], 1
    unknown = set(names) - set(chosen)
    if unknown:
        parser.error(f"unknown tables {sorted(unknown)}; valid: {', '.join(chosen)}")
    results: dict[str, dict[str, dict]] = {}
    for name in names:
        x, y, task = chosen[name]
        cells: dict[str, dict[str, list[float]]] = {}
        for seed in range(args.seeds):
            stratify = y if task == "classification" else None
            x_tr, x_te, y_tr, y_te = train_test_split(
                x, y, test_size=0.25, random_state=seed, stratify=stratify
            )
            # what make_pipeline(StandardScaler(), model) does, done once for every model (the
            # peers are not all scikit-learn estimators)
            scaler = StandardScaler().fit(x_tr)
            x_tr, x_te = scaler.transform(x_tr), scaler.transform(x_te)
            models = {**ours(task, seed), **scikit_learn(task, seed), **peers(task, seed)}
            if args.models:
                models = {k: v for k, v in models.items() if k in args.models.split(",")}
            for label, model in models.items():
                cell = cells.setdefault(label, {"metric": [], "seconds": []})
                start = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        model.fit(x_tr, y_tr)
                    except Exception as error:  # a peer that fails on a table is a result
                        cell["error"] = f"{type(error).__name__}: {error}"[:200]
                        continue
                    cell["seconds"].append(time.perf_counter() - start)
                    cell["metric"].append(metric(task, y_te, model.predict(x_te)))
        results[name] = {}
        for label, cell in cells.items():
            summary = {"task": task}
            if cell["metric"]:
                summary.update(
                    mean=statistics.mean(cell["metric"]),
                    std=statistics.pstdev(cell["metric"]),
                    fit_seconds=statistics.mean(cell["seconds"]),
                )
            if "error" in cell:
                summary["error"] = cell["error"]
            results[name][label] = summary
            shown = (
                f"{summary['mean']:.4f} ± {summary['std']:.4f}  {summary['fit_seconds']:.2f} s"
                if "mean" in summary
                else summary["error"]
            )
            print(f"{name:14s} {label:18s} {shown}", flush=True)
    print(
        json.dumps(
            {
                "benchmark": "tabular",
                "seeds": args.seeds,
                "results": results,
                "vs_pytsk": versus_pytsk(results),
            }
        )
    )


def versus_pytsk(results: dict[str, dict[str, dict]]) -> dict[str, dict]:
    """Our TSK beside the best PyTSK setting on each table."""
    comparison = {}
    for name, cells in results.items():
        settings = [k for k, _, _ in PYTSK_SETTINGS if "mean" in cells.get(k, {})]
        if not settings or "mean" not in cells["tsk"]:
            continue
        regression = cells["tsk"]["task"] == "regression"
        best = (min if regression else max)(settings, key=lambda k: cells[k]["mean"])
        ours_, theirs = cells["tsk"], cells[best]
        comparison[name] = {
            "tsk": ours_["mean"],
            "pytsk": theirs["mean"],
            "pytsk_setting": best,
            # regression: at or below PyTSK's RMSE; classes: within 0.01 of its accuracy
            "holds": ours_["mean"] <= theirs["mean"]
            if regression
            else ours_["mean"] >= theirs["mean"] - 0.01,
            "fit_time_ratio": ours_["fit_seconds"] / theirs["fit_seconds"],
            "fit_time_ratio_fastest": ours_["fit_seconds"]
            / min(cells[k]["fit_seconds"] for k in settings),
        }
    return comparison


if __name__ == "__main__":
    main()
