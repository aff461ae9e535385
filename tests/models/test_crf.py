"""LinearChainCRF: exact gradient, exact inference vs enumeration, on-line decoding, persistence, CRFsuite parity."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from models.crf import LinearChainCRF, OnlineDecoder, _Chain, _Objective, _SoftmaxObjective, _viterbi
from pipeline.errors import ConfigError, InputError


def sticky_sequences(
    rng: np.random.Generator,
    means: np.ndarray,
    *,
    n_sequences: int,
    n_steps: int,
    stay_prob: float,
    noise_std: float,
    labels: np.ndarray | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """HMM-like sampler: sticky Markov labels, observation = label mean (M,D) + Gaussian noise."""
    m = means.shape[0]
    labels = np.arange(m) if labels is None else labels
    xs, ys = [], []
    for _ in range(n_sequences):
        y = np.empty(n_steps, dtype=np.int64)
        y[0] = rng.integers(m)
        for t in range(1, n_steps):
            y[t] = y[t - 1] if rng.random() < stay_prob else (y[t - 1] + rng.integers(1, m)) % m
        xs.append(means[y] + noise_std * rng.normal(size=(n_steps, means.shape[1])))
        ys.append(labels[y])
    return xs, ys


def brute_force(u: np.ndarray, a: np.ndarray, pi: np.ndarray) -> tuple[float, np.ndarray, tuple[int, ...]]:
    """log Z, (T,M) marginals and the argmax path by enumerating all M^T label sequences."""
    t_len, m = u.shape
    paths = list(itertools.product(range(m), repeat=t_len))
    scores = np.array(
        [
            pi[p[0]] + sum(u[t, p[t]] for t in range(t_len)) + sum(a[p[t - 1], p[t]] for t in range(1, t_len))
            for p in paths
        ]
    )
    log_z = float(np.log(np.sum(np.exp(scores - scores.max()))) + scores.max())
    marg = np.zeros((t_len, m))
    for p, s in zip(paths, scores, strict=True):
        marg[np.arange(t_len), p] += np.exp(s - log_z)
    return log_z, marg, paths[int(np.argmax(scores))]


def fitted_model(seed: int = 0, n_features: int = 4) -> tuple[LinearChainCRF, list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(3, n_features))
    xs, ys = sticky_sequences(rng, means, n_sequences=4, n_steps=60, stay_prob=0.9, noise_std=1.0)
    return LinearChainCRF(l2=0.5, max_iter=100).fit(xs, ys, feature_config={"rate_hz": 10.0}), xs, ys


# ---- exactness --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_gradient_matches_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 9, size=4)
    lengths[0] = 1  # a length-1 sequence inside the stream
    n, d, m = int(lengths.sum()), 3, 3
    z = rng.normal(size=(n, d))
    y = rng.integers(0, m, size=n)
    is_start = np.zeros(n, dtype=bool)
    is_start[np.concatenate([[0], np.cumsum(lengths)[:-1]])] = True
    obj = _Objective(z, y, is_start, m, l2=0.7)
    theta = rng.normal(size=obj.size)
    analytic = obj(theta)[1]
    h = 1e-5
    numeric = np.array([(obj(theta + h * e)[0] - obj(theta - h * e)[0]) / (2 * h) for e in np.eye(obj.size)])
    np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-6)
    # independent check with scipy's forward differences
    np.testing.assert_allclose(analytic, approx_fprime(theta, lambda t: obj(t)[0], 1e-7), atol=1e-4)


@pytest.mark.parametrize(("seed", "t_len"), [(s, t) for s in range(3) for t in (1, 2, 5)])
def test_partition_marginals_viterbi_match_enumeration(seed: int, t_len: int) -> None:
    rng = np.random.default_rng(100 + seed)
    m = 3
    u, a, pi = 2 * rng.normal(size=(t_len, m)), 2 * rng.normal(size=(m, m)), rng.normal(size=m)
    log_z, marg, best = brute_force(u, a, pi)
    chain = _Chain(u, a, pi, np.zeros(t_len, dtype=bool))
    assert chain.log_z == pytest.approx(log_z, abs=1e-10)
    np.testing.assert_allclose(chain.marginals(), marg, atol=1e-12)
    assert tuple(_viterbi(u, a, pi)) == best


def test_stream_of_chains_factorises() -> None:
    """Concatenated sequences with resets give the sum of per-sequence log Z and per-sequence marginals."""
    rng = np.random.default_rng(7)
    m, a, pi = 3, rng.normal(size=(3, 3)), rng.normal(size=3)
    us = [rng.normal(size=(t, m)) for t in (3, 1, 4)]
    stream = np.concatenate(us)
    is_start = np.zeros(len(stream), dtype=bool)
    is_start[[0, 3, 4]] = True
    chain = _Chain(stream, a, pi, is_start)
    parts = [brute_force(u, a, pi) for u in us]
    assert chain.log_z == pytest.approx(sum(p[0] for p in parts), abs=1e-10)
    np.testing.assert_allclose(chain.marginals(), np.concatenate([p[1] for p in parts]), atol=1e-12)


def test_long_chain_scan_matches_sequential_recursion() -> None:
    """The blocked scan (many chunks) against the plain step-by-step recursions, forward and Viterbi."""
    rng = np.random.default_rng(3)
    t_len, m = 2000, 3
    u, a, pi = 3 * rng.normal(size=(t_len, m)), rng.normal(size=(m, m)), rng.normal(size=m)
    alpha = pi + u[0]
    delta, back = pi + u[0], []
    for t in range(1, t_len):
        s = alpha[:, None] + a
        alpha = np.log(np.exp(s - s.max(0)).sum(0)) + s.max(0) + u[t]
        s = delta[:, None] + a
        back.append(s.argmax(0))
        delta = s.max(0) + u[t]
    path = [int(delta.argmax())]
    for b in back[::-1]:
        path.append(int(b[path[-1]]))
    chain = _Chain(u, a, pi, np.zeros(t_len, dtype=bool))
    assert chain.log_z == pytest.approx(float(np.log(np.exp(alpha - alpha.max()).sum()) + alpha.max()), rel=1e-12)
    np.testing.assert_array_equal(_viterbi(u, a, pi), path[::-1])


def test_marginals_sum_to_one_and_extreme_inputs_stay_finite() -> None:
    model, xs, _ = fitted_model()
    p = model.predict_marginals(xs[0])
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)
    huge = xs[0].copy()
    huge[::3] *= 1e250
    huge[1::7] = -1e300
    for x in (huge, np.zeros((5, xs[0].shape[1])), xs[0][:1]):
        pm = model.predict_marginals(x)
        assert np.isfinite(pm).all()
        np.testing.assert_allclose(pm.sum(axis=1), 1.0, atol=1e-9)
        assert model.predict(x).shape == (x.shape[0],)
        dec = model.online()
        assert all(np.isfinite(dec.step(row)).all() for row in x)


# ---- fitting, labels, degenerate input ------------------------------------------------------------------


def test_fit_maps_arbitrary_int_labels_and_handles_degenerate_columns() -> None:
    rng = np.random.default_rng(11)
    means = rng.normal(size=(3, 3)) * 3
    xs, ys = sticky_sequences(
        rng, means, n_sequences=3, n_steps=40, stay_prob=0.9, noise_std=0.5, labels=np.array([-5, 7, 42])
    )
    xs = [np.column_stack([x, np.full(len(x), 3.0), 1e200 * x[:, :1]]) for x in xs]  # constant, huge
    xs.append(xs[0][:1])  # a length-1 sequence
    ys.append(ys[0][:1])
    model = LinearChainCRF(l2=1.0).fit(xs, ys)
    np.testing.assert_array_equal(model.classes_, [-5, 7, 42])
    assert model.W_.shape == (3, 5) and model.A_.shape == (3, 3) and model.pi_.shape == (3,)
    assert model.scale_[3] == 1.0 and model.mean_[3] == 3.0
    assert all(np.isfinite(v).all() for v in (model.W_, model.b_, model.A_, model.pi_, model.scale_))
    pred = model.predict(xs[:3])
    assert set(np.concatenate(pred)) <= {-5, 7, 42}
    assert np.mean(np.concatenate(pred) == np.concatenate(ys[:3])) > 0.9
    assert np.isfinite(model.log_likelihood(xs, ys))


def test_zero_length_inputs_give_empty_outputs() -> None:
    model, xs, _ = fitted_model()
    empty = np.zeros((0, xs[0].shape[1]))
    assert model.predict(empty).shape == (0,)
    assert model.predict_marginals(empty).shape == (0, 3)
    assert model.log_likelihood([empty], [np.zeros(0, dtype=int)]) == 0.0


@pytest.mark.parametrize(
    ("xs", "ys", "match"),
    [
        ([], [], "empty"),
        ([np.zeros((3, 2))], [], "label sequences"),
        ([np.zeros((3, 2))], [np.zeros(4, dtype=int)], "labels"),
        ([np.array([[0.0, np.nan], [1.0, 2.0]])], [np.zeros(2, dtype=int)], "NaN"),
        ([np.array([[0.0, np.inf]])], [np.zeros(1, dtype=int)], "NaN or infinite"),
        ([np.zeros((2, 2)), np.zeros((2, 3))], [np.zeros(2, dtype=int)] * 2, "features"),
        ([np.zeros(3)], [np.zeros(3, dtype=int)], r"\(T, D\)"),
        ([np.zeros((2, 2))], [np.array([0.5, 1.0])], "integers"),
    ],
)
def test_fit_rejects_bad_input(xs: list, ys: list, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LinearChainCRF().fit(xs, ys)


def test_fitted_likelihood_beats_perturbed_parameters() -> None:
    """The fit is a maximum of the penalised objective: nearby parameters score lower."""
    model, xs, ys = fitted_model(seed=2)
    penalty = 0.5 * model.l2 * sum(float(np.sum(v**2)) for v in (model.W_, model.b_, model.A_, model.pi_))
    best = model.log_likelihood(xs, ys) - penalty
    rng = np.random.default_rng(0)
    for _ in range(3):
        other = LinearChainCRF.__new__(LinearChainCRF)
        other.__dict__.update(model.__dict__)
        other.A_ = model.A_ + 0.05 * rng.normal(size=model.A_.shape)
        other.W_ = model.W_ + 0.05 * rng.normal(size=model.W_.shape)
        pen = 0.5 * model.l2 * sum(float(np.sum(v**2)) for v in (other.W_, other.b_, other.A_, other.pi_))
        assert other.log_likelihood(xs, ys) - pen < best


# ---- on-line decoding -----------------------------------------------------------------------------------


def test_online_filter_equals_smoothing_at_the_last_step_of_every_prefix() -> None:
    model, xs, _ = fitted_model(seed=1)
    x = xs[0][:25]
    dec = model.online("filter")
    for t in range(x.shape[0]):
        p = dec.step(x[t])
        np.testing.assert_allclose(p, model.predict_marginals(x[: t + 1])[-1], atol=1e-10)
        assert dec.label == model.classes_[int(np.argmax(p))]
        assert dec.proba is p
    dec.reset()
    assert dec.proba is None and dec.label is None
    np.testing.assert_allclose(dec.step(x[0]), model.predict_marginals(x[:1])[0], atol=1e-12)


def test_online_prefix_viterbi_is_last_label_of_prefix_viterbi_path() -> None:
    model, xs, _ = fitted_model(seed=4)
    x = xs[1][:40]
    dec = model.online("prefix-viterbi")
    for t in range(x.shape[0]):
        dec.step(x[t])
        assert dec.label == model.predict(x[: t + 1])[-1]
    with pytest.raises(ConfigError, match="online method"):
        model.online("smoother")


@pytest.mark.parametrize("method", ["filter", "prefix-viterbi"])
def test_an_unobserved_step_before_the_first_observation_leaves_the_chain_unstarted(method) -> None:
    model, xs, _ = fitted_model(seed=1)
    x = xs[0][:20]
    start = np.exp(model.pi_ - model.pi_.max())
    start /= start.sum()
    dec, fresh = model.online(method), model.online(method)
    for _ in range(3):
        np.testing.assert_allclose(dec.step_unobserved(), start, atol=1e-12)
        assert dec.label == model.classes_[int(np.argmax(start))]
    for t in range(x.shape[0]):
        np.testing.assert_allclose(dec.step(x[t]), fresh.step(x[t]), atol=1e-12)
        assert dec.label == fresh.label


def test_an_unobserved_step_after_observations_predicts_through_the_transitions() -> None:
    model, xs, _ = fitted_model(seed=3)
    x = xs[0][:12]
    dec = model.online("filter")
    for t in range(x.shape[0]):
        dec.step(x[t])
    before = model.predict_marginals(x)[-1]
    predicted = before @ np.exp(model.A_)
    predicted /= predicted.sum()
    np.testing.assert_allclose(dec.step_unobserved(), predicted, atol=1e-10)
    # A second one predicts from the first; an observation afterwards is weighed as usual.
    twice = predicted @ np.exp(model.A_)
    np.testing.assert_allclose(dec.step_unobserved(), twice / twice.sum(), atol=1e-10)
    z = (x[0] - model.mean_) / model.scale_
    after = (twice / twice.sum()) @ np.exp(model.A_) * np.exp(model.W_ @ z + model.b_)
    np.testing.assert_allclose(dec.step(x[0]), after / after.sum(), atol=1e-10)


def test_online_step_rejects_bad_observations() -> None:
    model, xs, _ = fitted_model()
    dec = model.online()
    with pytest.raises(ValueError, match="features"):
        dec.step(np.zeros(xs[0].shape[1] + 1))
    with pytest.raises(ValueError, match="NaN"):
        dec.step(np.full(xs[0].shape[1], np.nan))
    assert isinstance(dec, OnlineDecoder)


# ---- persistence ----------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path) -> None:
    model, xs, ys = fitted_model(seed=5)
    path = tmp_path / "crf.model"  # no .npz suffix: the file is written exactly where asked
    model.save(path)
    assert path.exists()
    loaded = LinearChainCRF.load(path)
    for x in xs:
        np.testing.assert_array_equal(loaded.predict(x), model.predict(x))
        np.testing.assert_array_equal(loaded.predict_marginals(x), model.predict_marginals(x))
    assert loaded.get_params() == model.get_params()
    assert loaded.feature_config_ == {"rate_hz": 10.0}
    np.testing.assert_array_equal(loaded.classes_, model.classes_)
    loaded.check_feature_config({"rate_hz": 10.0})


def test_load_errors(tmp_path) -> None:
    model, _, _ = fitted_model()
    with pytest.raises(InputError, match="not found"):
        LinearChainCRF.load(tmp_path / "missing.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(InputError):
        LinearChainCRF.load(garbage)
    other = tmp_path / "other.npz"
    np.savez(other, format=np.array("something-else"), version=np.array(1))
    with pytest.raises(InputError, match="not a boxintent-crf model"):
        LinearChainCRF.load(other)
    good = tmp_path / "good.npz"
    model.save(good)
    fields = dict(np.load(good))
    np.savez(tmp_path / "v99.npz", **(fields | {"version": np.array(99)}))
    with pytest.raises(InputError, match="version 99"):
        LinearChainCRF.load(tmp_path / "v99.npz")
    del fields["A"]
    np.savez(tmp_path / "partial.npz", **fields)
    with pytest.raises(InputError, match="incomplete"):
        LinearChainCRF.load(tmp_path / "partial.npz")


def test_check_feature_config_names_first_differing_key() -> None:
    model, _, _ = fitted_model()
    model.feature_config_ = {"a": 1, "b": [1, 2], "c": "x"}
    model.check_feature_config({"c": "x", "b": (1, 2), "a": 1})
    with pytest.raises(ConfigError, match="'b'"):
        model.check_feature_config({"a": 1, "b": [1, 3], "c": "y"})
    with pytest.raises(ConfigError, match="'d': not stored in the model .*retrain it: boxintent train"):
        model.check_feature_config({"a": 1, "b": [1, 2], "c": "x", "d": 0})
    model.feature_config_ = None
    with pytest.raises(ConfigError):
        model.check_feature_config({"a": 1})


def test_init_stores_parameters_only_and_fit_validates_them() -> None:
    model = LinearChainCRF(l2=-1.0)
    assert not hasattr(model, "W_")
    with pytest.raises(ConfigError, match="l2"):
        model.fit([np.zeros((2, 1))], [np.zeros(2, dtype=int)])
    with pytest.raises(ValueError, match="not fitted"):
        LinearChainCRF().predict(np.zeros((2, 1)))


# ---- parity with CRFsuite -------------------------------------------------------------------------------


def test_accuracy_matches_crfsuite_when_transitions_matter(tmp_path) -> None:
    pycrfsuite = pytest.importorskip("pycrfsuite")
    rng = np.random.default_rng(2024)
    d = 6
    means = rng.normal(size=(3, d))
    kw = {"n_steps": 300, "stay_prob": 0.95, "noise_std": 1.5}
    x_tr, y_tr = sticky_sequences(rng, means, n_sequences=6, **kw)
    x_te, y_te = sticky_sequences(rng, means, n_sequences=6, **kw)
    l2 = 1.0
    ours = LinearChainCRF(l2=l2, max_iter=300).fit(x_tr, y_tr)

    def items(x: np.ndarray) -> list[dict[str, float]]:
        z = ours._standardise(x)
        return [{f"f{j}": float(v) for j, v in enumerate(row)} | {"bias": 1.0} for row in z]

    trainer = pycrfsuite.Trainer(algorithm="lbfgs", verbose=False)
    trainer.set_params(
        {
            "c1": 0.0,
            "c2": l2 / 2,
            "max_iterations": 300,
            "feature.minfreq": -1e9,
            "feature.possible_states": True,
            "feature.possible_transitions": True,
        }
    )
    for x, y in zip(x_tr, y_tr, strict=True):
        trainer.append(items(x), [str(v) for v in y])
    trainer.train(str(tmp_path / "ref.crfsuite"))
    tagger = pycrfsuite.Tagger()
    tagger.open(str(tmp_path / "ref.crfsuite"))
    truth = np.concatenate(y_te)
    ref_acc = np.mean(np.concatenate([np.array(tagger.tag(items(x)), dtype=int) for x in x_te]) == truth)
    our_acc = np.mean(np.concatenate(ours.predict(x_te)) == truth)
    # the problem really needs the transitions: per-frame decisions are clearly worse
    frame_acc = np.mean(np.concatenate([ours._state_scores(x).argmax(axis=1) for x in x_te]) == truth)
    assert our_acc > frame_acc + 0.05
    assert abs(our_acc - ref_acc) <= 0.01
    # both optimise the same objective (c2 = l2/2), so the learned transitions agree
    info = tagger.info()
    ref_a = np.array([[info.transitions[(str(i), str(j))] for j in range(3)] for i in range(3)])
    np.testing.assert_allclose(ours.A_, ref_a, atol=0.15)


def test_load_of_a_file_that_is_no_archive_names_the_model_format(tmp_path):
    from models.crf import LinearChainCRF
    from pipeline.errors import InputError

    path = tmp_path / "garbage.npz"
    path.write_bytes(b"this is plain text, neither a zip archive nor a .npy array\n" * 4)
    with pytest.raises(InputError, match="not a boxintent model") as info:
        LinearChainCRF.load(path)
    assert "pickled" not in str(info.value)


def test_fit_from_init_reaches_the_same_optimum_in_fewer_iterations() -> None:
    model, xs, ys = fitted_model(seed=3)
    cold = LinearChainCRF(l2=model.l2, max_iter=500, tol=1e-10).fit(xs, ys)
    warm = LinearChainCRF(l2=model.l2, max_iter=500, tol=1e-10).fit(xs, ys, init=cold)
    assert warm.n_iter_ < cold.n_iter_
    for a, b in ((warm.W_, cold.W_), (warm.A_, cold.A_), (warm.b_, cold.b_), (warm.pi_, cold.pi_)):
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_fit_rejects_an_init_of_another_shape() -> None:
    model, xs, ys = fitted_model(seed=4, n_features=4)
    wider = [np.concatenate([x, x[:, :1]], axis=1) for x in xs]
    with pytest.raises(ValueError, match="init"):
        LinearChainCRF().fit(wider, ys, init=model)
    with pytest.raises(ValueError, match="not fitted"):
        LinearChainCRF().fit(xs, ys, init=LinearChainCRF())


# ---- piecewise training -----------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_logistic_regression_gradient_matches_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(12, 3))
    obj = _SoftmaxObjective(z, rng.integers(0, 3, size=12), 3, l2=0.7)
    theta = rng.normal(size=obj.size)
    numeric = approx_fprime(theta, lambda t: obj(t)[0], 1e-6)
    np.testing.assert_allclose(obj(theta)[1], numeric, rtol=1e-4, atol=1e-5)


def test_piecewise_state_factor_is_the_penalised_logistic_regression_optimum() -> None:
    rng = np.random.default_rng(11)
    means = rng.normal(size=(3, 4))
    xs, ys = sticky_sequences(rng, means, n_sequences=5, n_steps=80, stay_prob=0.95, noise_std=1.5)
    l2, scale = 2.0, 0.5
    model = LinearChainCRF(l2=l2, max_iter=500, tol=1e-10, training="piecewise", evidence_scale=scale).fit(xs, ys)
    y = np.concatenate(ys)
    prior = (np.bincount(y, minlength=3) + 1.0) / (y.size + 3)
    w, b = model.W_ / scale, model.b_ / scale + np.log(prior)  # undo the combination of the factors
    z = model._standardise(np.vstack(xs))
    u = z @ w.T + b
    p = np.exp(u - u.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    resid = np.eye(3)[y] - p
    # the penalised log-likelihood's gradient vanishes at its optimum (W penalised, b not)
    np.testing.assert_allclose(resid.T @ z, l2 * w, atol=1e-3 * y.size)
    np.testing.assert_allclose(resid.sum(axis=0), 0.0, atol=1e-3 * y.size)


def test_piecewise_transitions_are_the_smoothed_label_frequencies() -> None:
    ys = [np.array([0, 0, 0, 1, 1, 2]), np.array([2, 2, 2, 2]), np.array([0]), np.array([0, 1])]
    xs = [np.arange(len(y), dtype=float)[:, None] for y in ys]
    model = LinearChainCRF(training="piecewise").fit(xs, ys)
    # inside sequences: 0->0 x2, 0->1 x2, 1->1, 1->2, 2->2 x3 (no transition across sequence starts)
    counts = np.ones((3, 3)) + np.array([[2, 2, 0], [0, 1, 1], [0, 0, 3]])
    np.testing.assert_allclose(np.exp(model.A_), counts / counts.sum(axis=1, keepdims=True))
    np.testing.assert_allclose(np.exp(model.pi_), np.array([4, 1, 2]) / 7.0)  # firsts 0, 2, 0, 0 plus one each


def test_piecewise_model_decodes_like_a_joint_one_and_round_trips(tmp_path) -> None:
    rng = np.random.default_rng(3)
    means = rng.normal(size=(3, 4)) * 1.5
    xs, ys = sticky_sequences(rng, means, n_sequences=6, n_steps=80, stay_prob=0.95, noise_std=1.0)
    test_x, test_y = sticky_sequences(rng, means, n_sequences=2, n_steps=200, stay_prob=0.95, noise_std=1.0)
    model = LinearChainCRF(l2=1.0, training="piecewise", evidence_scale=0.5).fit(xs, ys)
    joint = LinearChainCRF(l2=1.0).fit(xs, ys)
    for x, y in zip(test_x, test_y, strict=True):
        dec = model.online()
        labels = np.array([dec.step(row).argmax() for row in x])
        assert (labels == y).mean() > 0.9
        assert abs((model.predict(x) == y).mean() - (joint.predict(x) == y).mean()) < 0.05
    model.save(tmp_path / "pw.npz")
    loaded = LinearChainCRF.load(tmp_path / "pw.npz")
    assert loaded.get_params() == model.get_params()
    np.testing.assert_array_equal(loaded.predict(test_x[0]), model.predict(test_x[0]))


def test_a_model_saved_before_piecewise_training_loads_as_joint(tmp_path) -> None:
    model, xs, _ = fitted_model(seed=2)
    model.save(tmp_path / "m.npz")
    fields = dict(np.load(tmp_path / "m.npz"))
    old = {k: v for k, v in model.get_params().items() if k not in ("training", "evidence_scale")}
    fields["hyperparameters"] = np.array(json.dumps(old, sort_keys=True))
    np.savez(tmp_path / "old.npz", **fields)
    loaded = LinearChainCRF.load(tmp_path / "old.npz")
    assert loaded.training == "joint" and loaded.evidence_scale == 1.0
    np.testing.assert_array_equal(loaded.predict(xs[0]), model.predict(xs[0]))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"training": "pairwise"}, "training must be one of"),
        ({"training": "piecewise", "evidence_scale": 0.0}, "evidence_scale"),
        ({"evidence_scale": 0.5}, "evidence_scale applies to piecewise training"),
    ],
)
def test_piecewise_settings_are_checked(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        LinearChainCRF(**kwargs).fit([np.zeros((2, 1))], [np.zeros(2, dtype=int)])


def test_piecewise_training_takes_no_starting_point() -> None:
    model, xs, ys = fitted_model()
    with pytest.raises(ValueError, match="init applies to joint training only"):
        LinearChainCRF(training="piecewise").fit(xs, ys, init=model)


@pytest.mark.parametrize("bad", [{"training": "pairwise"}, {"l2": -1.0}, {"training": "joint", "evidence_scale": 0.5}])
def test_load_refuses_invalid_stored_hyperparameters(tmp_path, bad: dict) -> None:
    model, _, _ = fitted_model(seed=1)
    model.save(tmp_path / "m.npz")
    fields = dict(np.load(tmp_path / "m.npz"))
    fields["hyperparameters"] = np.array(json.dumps(model.get_params() | bad, sort_keys=True))
    np.savez(tmp_path / "bad.npz", **fields)
    with pytest.raises(InputError, match="bad.npz: boxintent-crf model has invalid hyperparameters"):
        LinearChainCRF.load(tmp_path / "bad.npz")
