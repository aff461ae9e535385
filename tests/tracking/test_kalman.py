"""Constant-velocity box filter."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ConfigError
from tracking.kalman import (
    BoxFilter,
    CvModel,
    FilterBank,
    KalmanSettings,
    cv_process_noise,
    cv_transition,
    make_cv_filter,
    predict_filters,
    update_filters,
)


@pytest.mark.parametrize("dt_s", [1 / 30, 1 / 15, 0.5, 1.3])
def test_constant_velocity_prediction(dt_s):
    f = BoxFilter((0.2, -0.1), KalmanSettings())
    f.kf.x = np.array([0.2, -0.1, 0.3, -0.2])
    f.predict(dt_s)
    assert f.xy_m == pytest.approx([0.2 + 0.3 * dt_s, -0.1 - 0.2 * dt_s])
    assert f.v_mps == pytest.approx([0.3, -0.2])
    assert f.kf.x_prior == pytest.approx(f.state)


def test_coasting_damps_velocity_and_integrates_it():
    s = KalmanSettings(coast_velocity_tau_s=0.5)
    f = BoxFilter((0.0, 0.0), s)
    f.kf.x = np.array([0.0, 0.0, 0.4, 0.0])
    f.predict(1.0, coasting=True)
    a = np.exp(-1.0 / 0.5)
    assert f.v_mps[0] == pytest.approx(0.4 * a)
    assert f.xy_m[0] == pytest.approx(0.4 * 0.5 * (1 - a))


def test_covariance_grows_while_coasting_and_update_reduces_it():
    f = BoxFilter((0.0, 0.0), KalmanSettings(max_pos_std_m=0.5))
    stds = []
    for _ in range(60):
        f.predict(1 / 15, coasting=True)
        stds.append(f.pos_std_m)
    assert np.all(np.diff(stds) >= 0) and stds[-1] > 3 * stds[0]
    assert stds[-1] <= 0.5 + 1e-9  # capped
    before = f.pos_std_m
    f.update((0.01, 0.0))
    assert f.pos_std_m < before
    assert np.allclose(f.kf.x_post, f.state)
    assert np.all(np.linalg.eigvalsh(f.kf.P) > 0)


def test_inflated_measurement_noise_moves_the_estimate_less():
    moves = []
    for std in (0.02, 0.1):
        f = BoxFilter((0.0, 0.0), KalmanSettings())
        for _ in range(10):
            f.predict(1 / 15)
            f.update((0.0, 0.0))
        f.predict(1 / 15)
        f.update((0.05, 0.0), meas_std_m=std)
        moves.append(f.xy_m[0])
    assert 0 < moves[1] < moves[0]


def test_velocity_is_learned_from_irregular_timestamps():
    rng = np.random.default_rng(0)
    f = BoxFilter((0.0, 0.0), KalmanSettings(pos_meas_std_m=0.01))
    t = 0.0
    v = []
    for _ in range(200):
        dt = rng.uniform(0.02, 0.2)
        t += dt
        f.predict(dt)
        f.update((0.25 * t + rng.normal(0, 0.01), -0.1 * t + rng.normal(0, 0.01)))
        v.append(f.v_mps)
    # unbiased on average (a filter assuming a fixed step would be off by the step ratio)
    assert np.mean(v[100:], axis=0) == pytest.approx([0.25, -0.1], abs=0.02)


def test_factory_and_model_matrices():
    kf = make_cv_filter((1.0, 2.0), KalmanSettings(pos_meas_std_m=0.05))
    assert kf.x == pytest.approx([1.0, 2.0, 0.0, 0.0])
    assert kf.R == pytest.approx(np.eye(2) * 0.0025)
    F = cv_transition(0.5)
    assert F @ np.array([0, 0, 1.0, 2.0]) == pytest.approx([0.5, 1.0, 1.0, 2.0])
    Q = cv_process_noise(0.5, 2.0)
    assert Q == pytest.approx(Q.T)
    assert Q[0, 0] == pytest.approx(4.0 * 0.5**4 / 4)


@pytest.mark.parametrize("key", ["pos_meas_std_m", "accel_std_mps2", "init_vel_std_mps",
                                 "coast_velocity_tau_s", "max_pos_std_m"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf")])
def test_settings_are_validated(key, bad):
    with pytest.raises(ConfigError, match=key):
        KalmanSettings(**{key: bad})


def _random_walk_filters(n: int, settings: KalmanSettings, model: CvModel, seed: int) -> list[BoxFilter]:
    rng = np.random.default_rng(seed)
    return [BoxFilter(rng.uniform(-1, 1, 2), settings, model=model) for _ in range(n)]


@pytest.mark.parametrize("seed", [0, 1])
def test_batched_predict_and_update_match_the_per_box_filterpy_calls(seed):
    s = KalmanSettings(max_pos_std_m=0.08)  # small cap, so coasting filters hit it
    model = CvModel(s)
    single = _random_walk_filters(7, s, model, seed)
    batched = _random_walk_filters(7, s, model, seed)
    rng = np.random.default_rng(seed + 10)
    capped = 0
    for _ in range(150):
        dt = float(rng.choice([1 / 15, 1 / 30, rng.uniform(0.01, 0.4)]))
        coasting = rng.uniform(size=7) < 0.3
        for f, c in zip(single, coasting, strict=True):
            f.predict(dt, coasting=bool(c))
        X, P = predict_filters(batched, dt, coasting, model)
        capped += int(np.sum(np.isclose(P[:, 0, 0], s.max_pos_std_m**2)))
        seen = np.flatnonzero(~coasting)
        z = rng.uniform(-1, 1, (len(seen), 2))
        std = rng.uniform(0.01, 0.2, len(seen))
        for j, i in enumerate(seen):
            single[i].update(z[j], meas_std_m=std[j])
        update_filters([batched[i] for i in seen], z, std)
        for a, b in zip(single, batched, strict=True):
            for name in ("x", "P", "x_prior", "P_prior"):
                np.testing.assert_allclose(getattr(b.kf, name), getattr(a.kf, name), rtol=0, atol=1e-12)
        for i in seen:
            a, b = single[i].kf, batched[i].kf
            for name in ("x_post", "P_post", "y", "S", "SI", "K"):
                np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-12)
            assert b.log_likelihood == pytest.approx(a.log_likelihood, rel=1e-9)
    assert capped > 0


def test_batched_predict_without_elapsed_time_changes_nothing():
    s = KalmanSettings()
    model = CvModel(s)
    filters = _random_walk_filters(3, s, model, 2)
    for f in filters:
        f.kf.x = np.array([0.1, 0.2, 0.3, 0.4])
    before = [f.state for f in filters]
    X, _ = predict_filters(filters, 0.0, [False, True, False], model)
    assert np.array_equal(X, np.array(before))
    assert all(np.array_equal(f.state, b) for f, b in zip(filters, before, strict=True))
    assert predict_filters([], 0.1, [], model)[0].shape == (0, 4)


def test_model_caches_read_only_matrices_per_step_and_stays_bounded():
    s = KalmanSettings(coast_velocity_tau_s=0.4, accel_std_mps2=2.0)
    model = CvModel(s)
    F, Fc, Q = model.matrices(0.1)
    assert model.matrices(0.1)[0] is F
    assert np.array_equal(F, cv_transition(0.1))
    a = np.exp(-0.1 / 0.4)
    assert np.array_equal(Fc, cv_transition(0.1, velocity_decay=a, tau_s=0.4))
    assert np.array_equal(Q, cv_process_noise(0.1, 2.0))
    with pytest.raises(ValueError):
        F[0, 0] = 2.0
    for k in range(500):
        model.matrices(0.01 + k * 1e-4)
    assert len(model._steps) <= 64


def test_filter_bank_steps_match_per_box_filterpy_steps_while_rows_change():
    """The bank's in-place steps equal filterpy's own, also when filters join, leave or are
    stepped by filterpy directly between batched steps (their rebound arrays are read back)."""
    s = KalmanSettings(max_pos_std_m=0.08)
    model = CvModel(s)
    single = _random_walk_filters(6, s, model, 5)
    batched = _random_walk_filters(6, s, model, 5)
    bank = FilterBank(model)
    rng = np.random.default_rng(7)
    members = [0, 1, 2, 3]
    for step in range(120):
        if step % 25 == 24:  # rows change: one filter leaves, another joins
            members = sorted(set(members) ^ {int(rng.integers(6))}) or [0]
        dt = float(rng.choice([1 / 15, rng.uniform(0.01, 0.3)]))
        coasting = rng.uniform(size=len(members)) < 0.3
        for i, c in zip(members, coasting, strict=True):
            single[i].predict(dt, coasting=bool(c))
        bank.bind([batched[i] for i in members])
        X, _ = bank.predict(dt, coasting)
        assert all(batched[i].kf.x is not None and np.shares_memory(batched[i].kf.x, X) for i in members)
        rows = np.flatnonzero(~coasting if step % 3 else np.ones(len(members), dtype=bool))
        z = rng.uniform(-1, 1, (len(rows), 2))
        std = rng.uniform(0.01, 0.2, len(rows))
        for j, r in enumerate(rows.tolist()):
            single[members[r]].update(z[j], meas_std_m=std[j])
        if step % 7 == 3 and len(rows):  # a per-box filterpy step on a bound filter
            r = int(rows[0])
            bank.update(rows[1:], z[1:], std[1:])
            batched[members[r]].update(z[0], meas_std_m=std[0])
        else:
            bank.update(rows, z, std)
        for a, b in zip(single, batched, strict=True):
            for name in ("x", "P", "x_prior", "P_prior"):
                np.testing.assert_allclose(getattr(b.kf, name), getattr(a.kf, name), rtol=0, atol=1e-12)
        for r in rows.tolist():
            a, b = single[members[r]].kf, batched[members[r]].kf
            for name in ("x_post", "P_post", "y", "S", "SI", "K"):
                np.testing.assert_allclose(np.ravel(getattr(b, name)), np.ravel(getattr(a, name)), atol=1e-12)
            assert b.log_likelihood == pytest.approx(a.log_likelihood, rel=1e-9)


def test_filter_bank_refuses_filters_of_other_settings():
    bank = FilterBank(CvModel(KalmanSettings()))
    with pytest.raises(ValueError, match="settings"):
        bank.bind([BoxFilter((0.0, 0.0), KalmanSettings(pos_meas_std_m=0.05))])
