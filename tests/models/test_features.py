import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.features import (
    FEATURE_SETS,
    PROGRESS_NAMES,
    FeatureExtractor,
    FeatureParams,
    color_indices,
    feature_names,
    indicator_features,
    indicator_names,
    params_from_config,
    progress_features,
    simple_features,
    tls_residuals,
)
from pipeline.errors import ConfigError
from pipeline.records import COLORS, NS_PER_S, ActivePush, PushEvent, SceneSnapshot


def snap(xy, colors, *, pushes=(), active=(), t_s=0.0, radius_m=1.0, v=None, ids=None):
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = xy.shape[0]
    return SceneSnapshot(
        t_ns=int(round(t_s * NS_PER_S)),
        track_ids=tuple(range(n)) if ids is None else tuple(ids),
        colors=tuple(colors),
        xy_m=xy,
        v_mps=np.zeros((n, 2)) if v is None else np.asarray(v, dtype=float),
        pushes=tuple(pushes),
        active=tuple(active),
        arena_radius_m=radius_m,
    )


def push(track_id, color, end, start=(0.0, 0.0)):
    return PushEvent(track_id, color, 0, 1, tuple(start), tuple(end))


def values_by_name(extractor, snapshot):
    return dict(zip(extractor.names, extractor.step(snapshot).values.tolist(), strict=True))


def ci(colors):
    return color_indices(colors)


# --- simple features -------------------------------------------------------------------------------


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 90.0, 135.0, 179.0])
def test_f1_is_zero_for_boxes_on_a_line_at_any_angle(angle_deg):
    a = math.radians(angle_deg)
    s = np.linspace(-0.6, 0.6, 7)
    xy = np.column_stack((0.1 + s * math.cos(a), -0.2 + s * math.sin(a)))
    f = simple_features(xy, ci(["red", "green", "blue", "red", "green", "blue", "red"]))
    assert f[0] == pytest.approx(0.0, abs=1e-12)


def test_f1_measures_perpendicular_distance_not_vertical_offset():
    # A near-vertical line with one box 0.1 off it: y-on-x regression would be wildly off.
    xy = np.array([[0.0, -0.6], [0.0, -0.2], [0.0, 0.2], [0.0, 0.6], [0.1, 0.0], [-0.1, 0.0]])
    f = simple_features(xy, ci(COLORS * 2))
    assert f[0] == pytest.approx(np.mean([0, 0, 0, 0, 0.1, 0.1]), abs=1e-9)


def test_f2_zero_on_or_beyond_the_wall_and_one_at_the_centre():
    ang = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    on_wall = np.column_stack((np.cos(ang), np.sin(ang)))
    assert simple_features(on_wall, ci(COLORS * 2))[1] == pytest.approx(0.0, abs=1e-12)
    assert simple_features(on_wall * 1.2, ci(COLORS * 2))[1] == 0.0
    assert simple_features(np.zeros((3, 2)), ci(COLORS))[1] == pytest.approx(1.0)


def test_f3_small_for_tight_groups_large_for_mixed():
    groups = np.array([[0.5, 0.0], [0.55, 0.0], [-0.5, 0.0], [-0.55, 0.0], [0.0, 0.5], [0.0, 0.55]])
    cols = ["red", "red", "green", "green", "blue", "blue"]
    f_groups = simple_features(groups, ci(cols))
    f_mixed = simple_features(groups, ci(["red", "green", "blue", "red", "green", "blue"]))
    assert np.allclose(f_groups[2:], 0.025)
    assert np.all(f_mixed[2:] > 0.3)


def test_f3_zero_for_colour_with_zero_or_one_box():
    f = simple_features(np.array([[0.3, 0.1], [0.4, 0.1], [-0.5, 0.2]]), ci(["red", "red", "green"]))
    assert f[3] == 0.0 and f[4] == 0.0 and f[2] > 0.0


def test_features_are_in_arena_radii():
    xy = np.array([[0.1, 0.2], [0.5, -0.3], [-0.4, 0.4], [0.2, 0.6], [-0.7, -0.1], [0.0, -0.5]])
    cols = COLORS * 2
    pushes = [push(1, "green", (0.5, -0.3)), push(4, "green", (-0.7, -0.1))]
    active = [ActivePush(2, "blue", 0, (-0.2, 0.2), (-0.4, 0.4), (-0.1, 0.05))]
    a = FeatureExtractor().step(snap(xy, cols, pushes=pushes, active=active)).values
    big = [push(e.track_id, e.color, tuple(3 * np.array(e.end_xy_m))) for e in pushes]
    big_active = [ActivePush(2, "blue", 0, (-0.6, 0.6), (-1.2, 1.2), (-0.3, 0.15))]
    b = FeatureExtractor().step(snap(3 * xy, cols, pushes=big, active=big_active, radius_m=3.0)).values
    np.testing.assert_allclose(a, b, atol=1e-12)


# --- delta features --------------------------------------------------------------------------------


def test_delta_is_value_now_minus_value_w_seconds_ago():
    params = FeatureParams(feature_set="S+D", delta_w_s=1.0, rate_hz=2.0)
    fe = FeatureExtractor(params)
    rng = np.random.default_rng(3)
    cols = COLORS * 3
    scenes = [rng.uniform(-0.7, 0.7, (9, 2)) for _ in range(6)]
    simple = [simple_features(xy, ci(cols)) for xy in scenes]
    for k, xy in enumerate(scenes):
        v = fe.step(snap(xy, cols, t_s=0.5 * k)).values
        ref = max(k - 2, 0)  # w = 1 s = 2 observations; before that, the oldest (k = 0)
        np.testing.assert_allclose(v[:5], simple[k])
        np.testing.assert_allclose(v[5:], simple[k] - simple[ref], atol=1e-12)


def test_delta_history_resets_and_restarts_when_time_goes_back():
    fe = FeatureExtractor(FeatureParams(feature_set="D", delta_w_s=1.0))
    a = np.array([[0.1, 0.1], [0.5, 0.5], [-0.3, 0.2]])
    b = np.array([[0.6, 0.1], [-0.5, 0.5], [-0.3, -0.7]])
    fe.step(snap(a, COLORS, t_s=0.0))
    assert np.any(fe.step(snap(b, COLORS, t_s=0.5)).values != 0.0)
    fe.reset()
    assert np.all(fe.step(snap(b, COLORS, t_s=1.0)).values == 0.0)
    fe.step(snap(a, COLORS, t_s=1.5))
    assert np.all(fe.step(snap(b, COLORS, t_s=0.0)).values == 0.0)  # time went back: new history


def test_delta_buffer_is_bounded():
    fe = FeatureExtractor(FeatureParams(feature_set="D", delta_w_s=1.0, rate_hz=2.0))
    xy = np.array([[0.1, 0.1], [0.5, 0.5], [-0.3, 0.2]])
    for k in range(200):
        fe.step(snap(xy, COLORS, t_s=0.5 * k))
    assert len(fe._history) <= 4


def test_zero_window_drops_the_delta_block():
    p = FeatureParams(feature_set="S+D", delta_w_s=0.0)
    assert feature_names(p) == feature_names(FeatureParams(feature_set="S"))
    with pytest.raises(ConfigError, match="delta_w_s"):
        FeatureParams(feature_set="D", delta_w_s=0.0)


# --- indicator features ----------------------------------------------------------------------------


def test_f4_single_linkage_clusters_per_colour():
    p = FeatureParams(feature_set="S+I")
    # red: a chain of 4 at 0.2 spacing (ends 0.6 apart: connected only through the chain);
    # green: two separate pairs; blue: one lone box.
    xy = [
        [-0.6, 0.0], [-0.4, 0.0], [-0.2, 0.0], [0.0, 0.0],
        [0.5, 0.5], [0.6, 0.5], [0.5, -0.5], [0.6, -0.5],
        [-0.5, -0.6],
    ]  # fmt: skip
    cols = ["red"] * 4 + ["green"] * 4 + ["blue"]
    fe = FeatureExtractor(p)
    v = values_by_name(fe, snap(xy, cols))
    assert [v[f"f4_group_red_k{k}"] for k in range(2, 6)] == [1, 1, 1, 0]
    assert [v[f"f4_group_green_k{k}"] for k in range(2, 6)] == [1, 0, 0, 0]
    assert [v[f"f4_group_blue_k{k}"] for k in range(2, 6)] == [0, 0, 0, 0]


def test_f4_ignores_close_boxes_of_other_colours():
    xy = [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]
    v = values_by_name(FeatureExtractor(FeatureParams(feature_set="S+I")), snap(xy, COLORS))
    assert all(v[f"f4_group_{c}_k2"] == 0 for c in COLORS)


@pytest.mark.parametrize("counts", [(2, 2, 2), (5, 2, 3), (3, 4, 5), (2, 5, 4), (7, 1, 0)])
def test_fixed_vector_length_for_any_box_counts(counts):
    rng = np.random.default_rng(sum(counts))
    cols = [c for c, k in zip(COLORS, counts, strict=True) for _ in range(k)]
    xy = rng.uniform(-0.7, 0.7, (len(cols), 2))
    fe = FeatureExtractor()
    v = fe.step(snap(xy, cols, pushes=[push(0, cols[0], xy[0])])).values
    assert v.shape == (len(fe.names),) == (len(feature_names(FeatureParams())),)


def test_f5_f6_for_the_last_pushes_most_recent_first():
    p = FeatureParams(feature_set="S+I", eps_wall_r=0.15, eps_group_r=0.3)
    # Boxes: 0 red at the wall, 1 red, 2 red near 1, 3 green far from other greens, 4 green.
    xy = [[0.95, 0.0], [0.0, 0.0], [0.1, 0.0], [-0.5, 0.5], [0.5, -0.5]]
    cols = ["red", "red", "red", "green", "green"]
    pushes = [
        push(3, "green", (-0.5, 0.5)),  # 2nd last: far from the other green, not at the wall
        push(0, "red", (0.95, 0.0)),  # most recent: at the wall, far from other reds
    ]
    v = values_by_name(FeatureExtractor(p), snap(xy, cols, pushes=pushes))
    assert [v[f"f5_wall_last{k}"] for k in range(1, 5)] == [1, 0, 0, 0]
    assert [v[f"f6_group_last{k}"] for k in range(1, 5)] == [0, 0, 0, 0]
    pushes.append(push(2, "red", (0.1, 0.0)))  # next to red box 1
    v = values_by_name(FeatureExtractor(p), snap(xy, cols, pushes=pushes))
    assert [v[f"f5_wall_last{k}"] for k in range(1, 5)] == [0, 1, 0, 0]
    assert [v[f"f6_group_last{k}"] for k in range(1, 5)] == [1, 0, 0, 0]


def test_f6_does_not_count_the_pushed_box_itself_nor_other_colours():
    xy = [[0.0, 0.0], [0.05, 0.0]]
    p = FeatureParams(feature_set="S+I")
    own_only = values_by_name(FeatureExtractor(p), snap(xy[:1], ["red"], pushes=[push(0, "red", (0, 0))]))
    assert own_only["f6_group_last1"] == 0
    other_colour = values_by_name(FeatureExtractor(p), snap(xy, ["red", "blue"], pushes=[push(0, "red", (0, 0))]))
    assert other_colour["f6_group_last1"] == 0


def test_f7_last_three_and_four_pushes_on_a_line():
    p = FeatureParams(feature_set="S+I", eps_line_r=0.09)
    line = [(-0.5, 0.3), (0.0, 0.3), (0.5, 0.3)]
    ends = [(0.0, -0.6), *line]  # oldest off the line
    cols = ["red", "green", "blue", "red"]
    pushes = [push(i, cols[i], e) for i, e in enumerate(ends)]
    xy = np.array(ends)
    v = values_by_name(FeatureExtractor(p), snap(xy, cols, pushes=pushes))
    assert (v["f7_line_last3"], v["f7_line_last4"]) == (1, 0)
    v = values_by_name(FeatureExtractor(p), snap(xy, cols, pushes=pushes[:2]))
    assert (v["f7_line_last3"], v["f7_line_last4"]) == (0, 0)  # too few pushes


def test_indicator_pure_function_matches_extractor():
    rng = np.random.default_rng(7)
    cols = list(COLORS * 4)
    xy = rng.uniform(-0.8, 0.8, (12, 2))
    order = [3, 5, 0, 8, 2]
    pushes = [push(i, cols[i], xy[i]) for i in order]
    p = FeatureParams(feature_set="S+I")
    expect = FeatureExtractor(p).step(snap(xy, cols, pushes=pushes)).values[5:]
    got = indicator_features(xy, ci(cols), np.arange(12), xy[order], ci([cols[i] for i in order]), order, p)
    np.testing.assert_array_equal(got, expect)
    assert got.shape == (len(indicator_names(p)),)


# --- in-progress (P) features ----------------------------------------------------------------------


def p_values(xy, cols, moving, v, start, pushes_end=()):
    out = progress_features(
        np.asarray(xy, float), ci(cols), moving, np.asarray(v, float), np.asarray(start, float),
        np.asarray(pushes_end, float).reshape(-1, 2), FeatureParams(),
    )  # fmt: skip
    return dict(zip(PROGRESS_NAMES, out.tolist(), strict=True))


def test_moving_radially_outward_gives_wall_cosine_one():
    xy = [[0.3, 0.4], [-0.5, 0.1], [0.1, -0.6]]
    v = p_values(xy, COLORS, 0, (0.3, 0.4), (0.15, 0.2))
    assert v["p_moving"] == 1.0
    assert v["p_cos_wall"] == pytest.approx(1.0)
    assert v["p_gain_wall_r"] == pytest.approx(0.25)


def test_moving_toward_like_coloured_box_gives_groups_cosine_one():
    xy = [[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [-0.4, -0.4]]
    cols = ["red", "red", "blue", "green"]
    v = p_values(xy, cols, 0, (1.0, 0.0), (-0.2, 0.0))
    assert v["p_cos_like"] == pytest.approx(1.0)
    assert v["p_cos_like_centroid"] == pytest.approx(1.0)
    assert v["p_cos_unlike"] == pytest.approx(0.0, abs=1e-12)  # the blue box is straight "up"
    assert v["p_like_dist_r"] == pytest.approx(0.5)
    assert v["p_gain_like_r"] == pytest.approx(0.2)


def test_moving_toward_the_line_through_the_others():
    xy = [[-0.6, 0.0], [-0.2, 0.0], [0.3, 0.0], [0.6, 0.0], [0.1, 0.4]]
    cols = ["red", "green", "blue", "red", "green"]
    v = p_values(xy, cols, 4, (0.0, -0.5), (0.1, 0.6))
    assert v["p_cos_line"] == pytest.approx(1.0)
    assert v["p_line_dist_r"] == pytest.approx(0.4)
    assert v["p_gain_line_r"] == pytest.approx(0.2)
    away = p_values(xy, cols, 4, (0.0, 0.5), (0.1, 0.3))
    assert away["p_cos_line"] == pytest.approx(-1.0)


def test_heading_falls_back_to_displacement_when_velocity_is_zero():
    v = p_values([[0.3, 0.4], [-0.5, 0.1]], ["red", "green"], 0, (0.0, 0.0), (0.0, 0.0))
    assert v["p_cos_wall"] == pytest.approx(1.0)


def test_moving_features_zero_when_nothing_moves():
    xy = [[0.3, 0.4], [-0.5, 0.1], [0.1, -0.6]]
    v = p_values(xy, COLORS, -1, (0.0, 0.0), (0.0, 0.0))
    assert all(v[n] == 0.0 for n in PROGRESS_NAMES if n.startswith("p_"))


def test_extractor_uses_the_active_push():
    xy = [[0.3, 0.4], [-0.5, 0.1], [0.1, -0.6]]
    active = [ActivePush(0, "red", 0, (0.15, 0.2), (0.3, 0.4), (0.3, 0.4))]
    v = values_by_name(FeatureExtractor(), snap(xy, COLORS, active=active))
    assert v["p_moving"] == 1.0 and v["p_cos_wall"] == pytest.approx(1.0)


def test_goal_progress_fractions_and_colour_purity():
    # Groups: pairs of like colours -> like pairs, no mixed pairs.
    groups = [[0.5, 0.0], [0.6, 0.0], [-0.5, 0.0], [-0.6, 0.0], [0.0, 0.5], [0.0, 0.6]]
    g = p_values(groups, ["red", "red", "green", "green", "blue", "blue"], -1, (0, 0), (0, 0))
    assert g["g_frac_like"] == 1.0 and g["g_like_pairs"] == pytest.approx(0.5) and g["g_mixed_pairs"] == 0.0
    # A mixed-colour line of touching boxes -> mixed pairs, every box on the line.
    line = [[x, 0.2] for x in np.linspace(-0.5, 0.5, 6)]
    ln = p_values(line, COLORS * 2, -1, (0, 0), (0, 0))
    assert ln["g_frac_line"] == 1.0 and ln["g_mixed_pairs"] > 0.0 and ln["g_like_pairs"] == 0.0
    # All on the wall.
    ang = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    w = p_values(np.column_stack((np.cos(ang), np.sin(ang))) * 0.95, COLORS * 2, -1, (0, 0), (0, 0))
    assert w["g_frac_wall"] == 1.0


def test_push_end_shape_separates_a_streak_from_a_blob():
    streak = p_values([[0, 0]], ["red"], -1, (0, 0), (0, 0), [(-0.6, 0.1), (-0.2, 0.1), (0.2, 0.1), (0.6, 0.1)])
    blob = p_values([[0, 0]], ["red"], -1, (0, 0), (0, 0), [(0.0, 0.0), (0.1, 0.0), (0.0, 0.1), (0.1, 0.1)])
    assert streak["g_push_collinearity"] == pytest.approx(0.0, abs=1e-9)
    assert streak["g_push_extent_r"] == pytest.approx(1.2)
    assert blob["g_push_collinearity"] == pytest.approx(1.0)


# --- degenerate inputs -----------------------------------------------------------------------------


DEGENERATE = {
    "no boxes": ([], []),
    "one box": ([[0.2, 0.1]], ["red"]),
    "all at one point": ([[0.3, 0.3]] * 6, COLORS * 2),
    "one box per colour": ([[0.1, 0.2], [0.3, -0.1], [-0.4, 0.0]], COLORS),
    "exactly on the wall": ([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]], ["red", "red", "blue", "green"]),
    "all at the centre": ([[0.0, 0.0]] * 3, COLORS),
    "one colour missing": ([[0.1, 0.2], [0.3, -0.1]], ["red", "red"]),
}


@pytest.mark.parametrize("case", list(DEGENERATE))
@pytest.mark.parametrize("feature_set", list(FEATURE_SETS))
def test_no_nan_on_degenerate_scenes(case, feature_set):
    xy, cols = DEGENERATE[case]
    fe = FeatureExtractor(FeatureParams(feature_set=feature_set))
    active = [ActivePush(0, cols[0], 0, tuple(xy[0]), tuple(xy[0]), (0.0, 0.0))] if xy else []
    pushes = [push(0, cols[0], xy[0])] * 5 if xy else []
    for k, (pu, ac) in enumerate([((), ()), (pushes, ()), (pushes, active)]):
        v = fe.step(snap(xy, cols, pushes=pu, active=ac, t_s=k)).values
        assert v.shape == (len(fe.names),)
        assert np.all(np.isfinite(v))


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 15),
    seed=st.integers(0, 10_000),
    snap_to=st.sampled_from(["none", "point", "wall", "grid"]),
    n_pushes=st.integers(0, 6),
    moving=st.booleans(),
)
def test_property_finite_and_fixed_length(n, seed, snap_to, n_pushes, moving):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1.1, 1.1, (n, 2))
    if snap_to == "point":
        xy[:] = xy[:1] if n else xy
    elif snap_to == "wall" and n:
        xy /= np.maximum(np.linalg.norm(xy, axis=1, keepdims=True), 1e-300)
    elif snap_to == "grid":
        xy = np.round(xy * 2) / 2
    cols = [COLORS[i] for i in rng.integers(0, 3, n)]
    pushes = [push(int(i), cols[i], xy[i]) for i in rng.integers(0, n, n_pushes)] if n else []
    active = []
    if moving and n:
        i = int(rng.integers(0, n))
        active = [ActivePush(i, cols[i], 0, tuple(xy[i] * 0.5), tuple(xy[i]), tuple(rng.normal(size=2)))]
    fe = FeatureExtractor()
    for k in range(3):
        v = fe.step(snap(xy, cols, pushes=pushes, active=active, t_s=0.5 * k)).values
        assert v.shape == (len(fe.names),)
        assert np.all(np.isfinite(v))


def test_tls_residuals_small_cases():
    assert tls_residuals(np.zeros((0, 2))).shape == (0,)
    np.testing.assert_array_equal(tls_residuals(np.array([[0.0, 0.0], [1.0, 1.0]])), [0.0, 0.0])


# --- parameters and configuration ------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"feature_set": "S+X"}, "feature_set"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"delta_w_s": -1.0}, "delta_w_s"),
        ({"eps_group_r": 0.0}, "eps_group_r"),
        ({"eps_wall_r": 3.0}, "eps_wall_r"),
        ({"eps_line_r": -0.1}, "eps_line_r"),
        ({"max_boxes_per_color": 1}, "max_boxes_per_color"),
        ({"last_pushes": 2}, "last_pushes"),
        ({"last_pushes": 4.0}, "last_pushes"),
        ({"max_boxes_per_color": 4.5}, "max_boxes_per_color"),
    ],
)
def test_params_validation_names_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        FeatureParams(**kwargs)


def test_feature_set_names_and_lengths():
    p = FeatureParams()
    n_i = len(indicator_names(p))
    assert n_i == 3 * 4 + 4 + 4 + 2
    expected = {"S": 5, "D": 5, "S+D": 10, "S+D+I": 10 + n_i, "D+I": 5 + n_i, "S+D+I+P": 10 + n_i + len(PROGRESS_NAMES)}
    for name, length in expected.items():
        assert len(feature_names(p, name)) == length
        assert len(set(feature_names(p, name))) == length


def test_config_round_trip_through_json():
    fe = FeatureExtractor(FeatureParams(feature_set="S+D+I", delta_w_s=3.0, eps_group_r=0.25))
    cfg = json.loads(json.dumps(fe.config()))
    assert cfg["names"] == fe.names and cfg["version"] >= 1
    assert params_from_config(cfg) == fe.params
    with pytest.raises(ConfigError, match="names"):
        params_from_config({**cfg, "names": cfg["names"][:-1]})
    with pytest.raises(ConfigError, match="version"):
        params_from_config({**cfg, "version": 999})


def test_unknown_colour_is_rejected():
    with pytest.raises(ValueError, match="purple"):
        FeatureExtractor().step(snap([[0.0, 0.0]], ["purple"]))
