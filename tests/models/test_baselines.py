import numpy as np
import pytest

from models.baselines import DecisionTreeBaseline, LogisticBaseline
from pipeline.records import LABELS


def toy_sequences(n_seq, seed):
    """Label = which third of the first feature's range x0 lies in; a noise feature beside it."""
    rng = np.random.default_rng(seed)
    X_list, y_list = [], []
    for _ in range(n_seq):
        x0 = rng.uniform(0.0, 3.0, 60)
        X_list.append(np.column_stack((x0, rng.normal(size=60))))
        y_list.append(np.minimum(x0.astype(int), 2))
    return X_list, y_list


@pytest.mark.parametrize("model", [DecisionTreeBaseline(), LogisticBaseline(c=100.0)])
def test_learns_a_separable_toy_problem(model):
    X_train, y_train = toy_sequences(8, seed=0)
    X_test, y_test = toy_sequences(3, seed=1)
    assert model.fit(X_train, y_train) is model
    assert list(model.classes_) == [0, 1, 2]
    acc = np.mean(np.concatenate(model.predict_list(X_test)) == np.concatenate(y_test))
    assert acc >= 0.95
    p = model.predict_proba(X_test[0])
    assert p.shape == (60, 3)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    np.testing.assert_array_equal(model.classes_[p.argmax(axis=1)], model.predict(X_test[0]))


def test_tree_cannot_learn_shuffled_labels():
    X_train, y_train = toy_sequences(8, seed=0)
    shuffled = [np.random.default_rng(2).permutation(y) for y in y_train]
    X_test, y_test = toy_sequences(3, seed=1)
    model = DecisionTreeBaseline().fit(X_train, shuffled)
    acc = np.mean(np.concatenate(model.predict_list(X_test)) == np.concatenate(y_test))
    assert acc < 0.6


def test_string_labels_and_online_stepper():
    X_train, y_train = toy_sequences(4, seed=3)
    model = DecisionTreeBaseline().fit(X_train, [[LABELS[i] for i in y] for y in y_train])
    assert list(model.classes_) == [0, 1, 2]
    stepper = model.online("filter")
    x = X_train[0][5]
    np.testing.assert_allclose(stepper.step(x), model.predict_proba(x[None, :])[0])


def test_errors():
    with pytest.raises(RuntimeError, match="not fitted"):
        DecisionTreeBaseline().predict(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="labels"):
        DecisionTreeBaseline().fit([np.zeros((2, 2))], [["to-sky", "to-line"]])
    with pytest.raises(ValueError, match="observations"):
        DecisionTreeBaseline().fit([np.zeros((3, 2))], [[0, 1]])
    model = DecisionTreeBaseline().fit(*toy_sequences(2, seed=0))
    with pytest.raises(ValueError, match="features"):
        model.predict(np.zeros((2, 5)))
