"""Per-observation baselines (no temporal model), with the CRF's fit/predict-on-sequences interface.

The study compares its CRF with a decision tree that labels every observation on its own
(Section IV.C.4); `DecisionTreeBaseline` is that tree. `LogisticBaseline` is a linear
per-observation model: if it matches the tree, the features (not the tree's splits) carry the
signal; if the CRF beats both, the gain is the temporal chain.

Labels are indices into `pipeline.records.LABELS` (label strings are accepted and mapped);
`classes_` holds the indices seen in training, in ascending order, as for the CRF.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.tree import DecisionTreeClassifier

from pipeline.records import LABELS


def _label_indices(y: Sequence | np.ndarray) -> np.ndarray:
    arr = np.asarray(y)
    if arr.dtype.kind in "US" or arr.dtype == object:
        try:
            return np.array([LABELS.index(str(v)) for v in arr.reshape(-1)], dtype=int)
        except ValueError:
            raise ValueError(f"labels must be in {LABELS} or their indices") from None
    out = arr.astype(int).reshape(-1)
    if out.size and (out.min() < 0 or out.max() >= len(LABELS)):
        raise ValueError(f"label indices must be in [0, {len(LABELS) - 1}]")
    return out


def _stack(X_list: Sequence[np.ndarray], y_list: Sequence) -> tuple[np.ndarray, np.ndarray]:
    if len(X_list) != len(y_list) or not X_list:
        raise ValueError("X_list and y_list must be non-empty and of equal length")
    Xs, ys = [], []
    for X, y in zip(X_list, y_list, strict=True):
        X = np.asarray(X, dtype=float)
        if X.ndim != 2:
            raise ValueError(f"each X must be (T, D), got shape {X.shape}")
        yi = _label_indices(y)
        if yi.shape[0] != X.shape[0]:
            raise ValueError(f"X has {X.shape[0]} observations but y has {yi.shape[0]} labels")
        Xs.append(X)
        ys.append(yi)
    return np.vstack(Xs), np.concatenate(ys)


class _PerObservation:
    """Shared sequence interface over an sklearn classifier made by `_make()`."""

    def _make(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def fit(self, X_list: Sequence[np.ndarray], y_list: Sequence) -> _PerObservation:
        """X_list: sequences (T_i, D); y_list: (T_i,) labels. Observations are pooled, order ignored."""
        X, y = _stack(X_list, y_list)
        self.model_ = self._make().fit(X, y)
        self.classes_ = np.asarray(self.model_.classes_, dtype=int)
        self.n_features_in_ = X.shape[1]
        return self

    def _check(self, X: np.ndarray) -> np.ndarray:
        if not hasattr(self, "model_"):
            raise RuntimeError(f"{type(self).__name__} is not fitted; call fit first")
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            X = X[None, :]
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features, the model was fitted on {self.n_features_in_}")
        return X

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(T, D) one sequence -> (T,) label indices."""
        X = self._check(X)
        return np.asarray(self.model_.predict(X), dtype=int)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(T, D) -> (T, len(classes_)) probabilities, columns in `classes_` order."""
        X = self._check(X)
        return self.model_.predict_proba(X)

    def predict_list(self, X_list: Sequence[np.ndarray]) -> list[np.ndarray]:
        return [self.predict(X) for X in X_list]

    def online(self, method: str = "filter") -> _OnlineStepper:
        """A per-observation stepper (`.step(x) -> p over classes_`); `method` is accepted for
        interface parity with the CRF and ignored: a per-observation model has no history."""
        return _OnlineStepper(self)


class _OnlineStepper:
    def __init__(self, model: _PerObservation) -> None:
        self._model = model

    def step(self, x: np.ndarray) -> np.ndarray:
        return self._model.predict_proba(np.asarray(x, dtype=float).reshape(1, -1))[0]

    def reset(self) -> None:
        pass


class DecisionTreeBaseline(_PerObservation):
    """The study's decision tree: one observation, one label.

    Defaults: depth 8 and 10 samples a leaf keep the tree from memorising single observations
    (at 2 Hz a goal segment is tens of highly correlated observations); balanced class weights
    because goal segments differ in length.
    """

    def __init__(
        self,
        *,
        max_depth: int | None = 8,
        min_samples_leaf: int = 10,
        class_weight: str | None = "balanced",
        random_state: int = 0,
    ) -> None:
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.class_weight = class_weight
        self.random_state = random_state

    def _make(self) -> DecisionTreeClassifier:
        return DecisionTreeClassifier(
            max_depth=self.max_depth,
            min_samples_leaf=self.min_samples_leaf,
            class_weight=self.class_weight,
            random_state=self.random_state,
        )


class LogisticBaseline(_PerObservation):
    """Multinomial logistic regression on standardised features (a linear per-observation reference)."""

    def __init__(self, *, c: float = 1.0, class_weight: str | None = "balanced", max_iter: int = 1000) -> None:
        self.c = c
        self.class_weight = class_weight
        self.max_iter = max_iter

    def _make(self):
        return make_pipeline(
            StandardScaler(),
            LogisticRegression(C=self.c, class_weight=self.class_weight, max_iter=self.max_iter),
        )
