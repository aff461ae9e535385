import dataclasses
import itertools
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
from models.goal_evidence import EVIDENCE_NAMES
from models.push_gains import GAIN_NAMES
from pipeline.errors import ConfigError
from pipeline.records import COLORS, NS_PER_S, ActivePush, PushEvent, SceneSnapshot

# Every block, so tests of any block work whatever the default set is.
ALL_BLOCKS = FeatureParams(feature_set="S+D+I+P+E")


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
    a = FeatureExtractor(ALL_BLOCKS).step(snap(xy, cols, pushes=pushes, active=active)).values
    big = [push(e.track_id, e.color, tuple(3 * np.array(e.end_xy_m))) for e in pushes]
    big_active = [ActivePush(2, "blue", 0, (-0.6, 0.6), (-1.2, 1.2), (-0.3, 0.15))]
    b = FeatureExtractor(ALL_BLOCKS).step(snap(3 * xy, cols, pushes=big, active=big_active, radius_m=3.0)).values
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


def test_delta_history_restarts_when_the_track_set_changes():
    # A video that starts on a dark frame: no boxes at the first observation. Measured against that
    # empty set, every delta would be the whole value for w seconds.
    fe = FeatureExtractor(FeatureParams(feature_set="D", delta_w_s=8.0))
    a = np.array([[0.1, 0.1], [0.5, 0.5], [-0.3, 0.2]])
    b = np.array([[0.6, 0.1], [-0.5, 0.5], [-0.3, -0.7]])
    fe.step(snap(np.zeros((0, 2)), (), t_s=0.0))
    assert np.all(fe.step(snap(a, COLORS, t_s=0.5)).values == 0.0)
    moved = fe.step(snap(b, COLORS, t_s=1.0)).values
    np.testing.assert_allclose(moved, simple_features(b, ci(COLORS)) - simple_features(a, ci(COLORS)), atol=1e-12)
    # A box found late (a fourth track) starts another history; the same ids keep theirs.
    late = np.vstack([b, [[0.2, -0.4]]])
    assert np.all(fe.step(snap(late, [*COLORS, "red"], t_s=1.5)).values == 0.0)
    assert np.any(fe.step(snap(late * 0.5, [*COLORS, "red"], t_s=2.0)).values != 0.0)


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
    fe = FeatureExtractor(ALL_BLOCKS)
    v = fe.step(snap(xy, cols, pushes=[push(0, cols[0], xy[0])])).values
    assert v.shape == (len(fe.names),) == (len(feature_names(ALL_BLOCKS)),)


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
    v = values_by_name(FeatureExtractor(ALL_BLOCKS), snap(xy, COLORS, active=active))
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
    fe = FeatureExtractor(ALL_BLOCKS)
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
    n_p, n_e = len(PROGRESS_NAMES), len(EVIDENCE_NAMES)
    expected = {"S": 5, "D": 5, "S+D": 10, "S+D+I": 10 + n_i, "D+I": 5 + n_i, "S+D+I+P": 10 + n_i + n_p}
    expected |= {"S+D+E": 10 + n_e, "S+D+I+P+E": 10 + n_i + n_p + n_e}
    expected |= {"S+D+E+G": 10 + n_e + len(GAIN_NAMES), "S+D+I+P+E+G": 10 + n_i + n_p + n_e + len(GAIN_NAMES)}
    for name, length in expected.items():
        assert len(feature_names(p, name)) == length
        assert len(set(feature_names(p, name))) == length


def test_evidence_block_is_in_the_vector_and_follows_the_scene():
    # Nine boxes on the wall, then one pushed well inside: the E entries say the wall layout was left.
    n = 9
    phi = 2 * np.pi * np.arange(n) / n
    xy = 1.4 * np.stack([np.cos(phi), np.sin(phi)], axis=1)  # arena radius 1.5 m
    colors = tuple(COLORS[k % 3] for k in range(n))
    fe = FeatureExtractor(FeatureParams(feature_set="S+D+E"))
    names = fe.names
    assert names[10:] == list(EVIDENCE_NAMES)

    def snap(t_s, xy_m, pushes=()):
        return SceneSnapshot(int(t_s * NS_PER_S), tuple(range(n)), colors, xy_m, np.zeros((n, 2)), pushes, (), 1.5)

    first = dict(zip(names, fe.step(snap(0.0, xy)).values, strict=True))
    moved = xy.copy()
    moved[0] *= 0.3
    push = PushEvent(0, colors[0], NS_PER_S // 2, NS_PER_S, tuple(xy[0]), tuple(moved[0]))
    later = dict(zip(names, fe.step(snap(2.0, moved, (push,))).values, strict=True))
    assert first["e_done_to-wall"] == 1.0 and first["e_left_to-wall"] == 0.0 and first["e_gone_to-wall"] == 0.0
    # One box of nine pushed since the wall layout was finished: that completion fades by a ninth.
    assert later["e_left_to-wall"] == 1.0 and later["e_gone_to-wall"] == pytest.approx(1.0 - 1.0 / n)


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
        FeatureExtractor(ALL_BLOCKS).step(snap([[0.0, 0.0]], ["purple"]))


# --- the fast step against a straightforward reference ---------------------------------------------
# The extractor shares one line fit, one close-pair sweep and cached push-end quantities between
# blocks and steps. This reference computes every feature from its definition alone, with numpy,
# eigen-decompositions for the line fits and scipy's connected components for the clusters.


def ref_line(pts):
    """(K,2) -> (centroid (2,), unit normal (2,), unit direction (2,), eigenvalues ascending (2,))."""
    c = pts.mean(axis=0)
    d = pts - c
    evals, evecs = np.linalg.eigh(d.T @ d)
    return c, evecs[:, 0], evecs[:, 1], evals


def ref_residuals(pts):
    if len(pts) <= 2:
        return np.zeros(len(pts))
    c, normal, _, _ = ref_line(pts)
    return np.abs((pts - c) @ normal)


def ref_unit(d):
    norm = np.linalg.norm(d)
    return d / norm if norm > 1e-12 else np.zeros(2)


def ref_simple(xy, ci):
    if len(xy) == 0:
        return np.zeros(5)
    f3 = [np.linalg.norm(xy[ci == c] - xy[ci == c].mean(axis=0), axis=1).mean() if (ci == c).sum() > 1 else 0.0
          for c in range(3)]  # fmt: skip
    return np.array([ref_residuals(xy).mean(), np.maximum(1 - np.linalg.norm(xy, axis=1), 0).mean(), *f3])


def ref_indicators(xy, ci, ids, ends, end_ci, end_ids, p):
    from scipy.sparse.csgraph import connected_components

    n = len(xy)
    dist = np.linalg.norm(xy[:, None] - xy[None, :], axis=2) if n else np.zeros((0, 0))
    like = (dist <= p.eps_group_r) & (ci[:, None] == ci[None, :])
    largest = np.zeros(3, dtype=int)
    if n:
        _, comp = connected_components(like, directed=False)
        for k in np.unique(comp):
            members = comp == k
            largest[ci[members][0]] = max(largest[ci[members][0]], members.sum())
    out = [float(largest[c] >= k) for c in range(3) for k in range(2, p.max_boxes_per_color + 1)]
    last = p.last_pushes
    out += [float(1 - np.linalg.norm(e) <= p.eps_wall_r) for e in ends] + [0.0] * (last - len(ends))
    for e, c, i in zip(ends, end_ci, end_ids, strict=True):
        others = (ci == c) & (ids != i)
        out.append(float(np.any(np.linalg.norm(xy[others] - e, axis=1) <= p.eps_group_r)))
    out += [0.0] * (last - len(ends))
    out += [float(len(ends) >= b and ref_residuals(ends[:b]).max() <= p.eps_line_r) for b in range(3, last + 1)]
    return np.array(out)


def ref_progress(xy, ci, moving, v, start, ends, p):
    n = len(xy)
    out = dict.fromkeys(PROGRESS_NAMES, 0.0)
    if n:
        dist = np.linalg.norm(xy[:, None] - xy[None, :], axis=2)
        close = (dist <= p.eps_group_r) & ~np.eye(n, dtype=bool)
        same = ci[:, None] == ci[None, :]
        out["g_frac_wall"] = np.mean(1 - np.linalg.norm(xy, axis=1) <= p.eps_wall_r)
        out["g_frac_like"] = np.mean((close & same).any(axis=1))
        out["g_frac_line"] = np.mean(ref_residuals(xy) <= p.eps_line_r) if n >= 3 else 0.0
        out["g_like_pairs"] = (close & same).sum() / 2 / n
        out["g_mixed_pairs"] = (close & ~same).sum() / 2 / n
    out["g_push_collinearity"] = 1.0
    if len(ends) >= 2:
        c, normal, direction, _ = ref_line(ends)
        along = (ends - c) @ direction
        out["g_push_extent_r"] = along.max() - along.min()
        if len(ends) >= 3 and along @ along > 1e-12:
            across = (ends - c) @ normal
            out["g_push_collinearity"] = math.sqrt((across @ across) / (along @ along))
    if moving < 0:
        return np.array(list(out.values()))
    m = xy[moving]
    h = ref_unit(v) if np.linalg.norm(v) > 1e-6 else ref_unit(m - start)
    others = np.delete(np.arange(n), moving)
    like = others[ci[others] == ci[moving]]
    unlike = others[ci[others] != ci[moving]]
    out["p_moving"] = 1.0
    out["p_cos_wall"] = h @ ref_unit(m)
    out["p_wall_dist_r"] = max(1 - np.linalg.norm(m), 0.0)
    out["p_gain_wall_r"] = max(1 - np.linalg.norm(start), 0.0) - out["p_wall_dist_r"]
    out["p_like_dist_r"] = 2.0
    if len(like):
        d = np.linalg.norm(xy[like] - m, axis=1)
        out["p_cos_like"] = h @ ref_unit(xy[like[np.argmin(d)]] - m)
        out["p_cos_like_centroid"] = h @ ref_unit(xy[like].mean(axis=0) - m)
        out["p_like_dist_r"] = d.min()
        out["p_gain_like_r"] = np.linalg.norm(xy[like] - start, axis=1).min() - d.min()
    if len(unlike):
        d = np.linalg.norm(xy[unlike] - m, axis=1)
        out["p_cos_unlike"] = h @ ref_unit(xy[unlike[np.argmin(d)]] - m)
    if len(others) >= 2:
        c, normal, _, _ = ref_line(xy[others])
        signed = (m - c) @ normal
        if abs(signed) > 1e-12:
            out["p_cos_line"] = -np.sign(signed) * (h @ normal)
        out["p_line_dist_r"] = abs(signed)
        out["p_gain_line_r"] = abs((start - c) @ normal) - abs(signed)
    return np.array(list(out.values()))


def ref_moves(s):
    """The snapshot with each run of one box's consecutive pushes as one push (first start, last
    end), and an active push of the last run's box continuing that run."""
    moves = []
    for track_id, run in itertools.groupby(s.pushes, key=lambda e: e.track_id):
        run = list(run)
        moves.append(PushEvent(track_id, run[0].color, run[0].t_start_ns, run[-1].t_end_ns,
                               run[0].start_xy_m, run[-1].end_xy_m))  # fmt: skip
    active = list(s.active)
    for k, a in enumerate(active):
        if moves and a.track_id == moves[-1].track_id:
            last = moves.pop()
            active[k] = ActivePush(a.track_id, a.color, last.t_start_ns, last.start_xy_m, a.xy_m, a.v_mps)
            break
    return dataclasses.replace(s, pushes=tuple(moves), active=tuple(active))


class ReferenceExtractor:
    """Every block from its definition for each snapshot; the delta history kept as a plain list."""

    def __init__(self, params):
        self.params = params
        self.history = []

    def step(self, s):
        p = self.params
        if p.join_strokes:
            s = ref_moves(s)
        scale = 1.0 / s.arena_radius_m
        xy = np.asarray(s.xy_m, dtype=float).reshape(-1, 2) * scale
        ci = ci_ = color_indices(s.colors)
        ids = np.array(s.track_ids, dtype=int)
        moving, v, start = -1, np.zeros(2), np.zeros(2)
        if "P" in p.blocks and s.active:
            best = max(s.active, key=lambda a: a.v_mps[0] ** 2 + a.v_mps[1] ** 2)
            v = np.array(best.v_mps) * scale
            start = np.array(best.start_xy_m) * scale
            if best.track_id in s.track_ids:
                moving = s.track_ids.index(best.track_id)
                if np.linalg.norm(v) <= 1e-6:
                    v = np.asarray(s.v_mps[moving], dtype=float) * scale
            else:
                moving = len(xy)
                xy = np.vstack([xy, np.array(best.xy_m) * scale])
                ci_ = np.append(ci, COLORS.index(best.color))
                ids = np.append(ids, best.track_id)
        recent = s.pushes[::-1][: p.last_pushes]
        ends = np.array([e.end_xy_m for e in recent], dtype=float).reshape(-1, 2) * scale
        end_ci = color_indices([e.color for e in recent])
        end_ids = np.array([e.track_id for e in recent], dtype=int)
        simple = ref_simple(xy, ci_)
        # A new history when time goes back or the boxes are others: a delta compares the same boxes.
        if self.history and (s.t_ns <= self.history[-1][0] or s.track_ids != self.history_ids):
            self.history = []
        self.history_ids = s.track_ids
        self.history.append((s.t_ns, simple))
        before = [f for t, f in self.history if t <= s.t_ns - round(p.delta_w_s * NS_PER_S)]
        blocks = {
            "S": simple,
            "D": simple - (before[-1] if before else self.history[0][1]),
            "I": lambda: ref_indicators(xy, ci_, ids, ends, end_ci, end_ids, p),
            "P": lambda: ref_progress(xy, ci_, moving, v, start, ends, p),
        }
        return np.concatenate([blocks[b]() if callable(blocks[b]) else blocks[b] for b in p.blocks])


def random_scene_sequence(rng, length):
    """Snapshots of one wandering scene: boxes drift, pushes accumulate, tracks and arena size change."""
    n = int(rng.integers(3, 16))
    radius = float(rng.uniform(0.6, 2.5))
    ids = list(range(100, 100 + n))
    cols = [COLORS[i] for i in rng.integers(0, 3, n)]
    xy = rng.uniform(-0.9, 0.9, (n, 2)) * radius
    pushes, out = [], []
    t_s = 0.0
    for k in range(length):
        t_s += 0.5 if rng.random() > 0.05 else -3.0  # sometimes time goes back
        xy = xy + rng.normal(0, 0.03 * radius, xy.shape) * (rng.random((len(xy), 1)) < 0.3)
        if rng.random() < 0.05 and len(ids) > 3:  # a track is lost
            j = int(rng.integers(len(ids)))
            del ids[j], cols[j]
            xy = np.delete(xy, j, axis=0)
        if rng.random() < 0.05:  # the arena is re-measured
            xy *= 1.5 / radius
            pushes = [PushEvent(e.track_id, e.color, 0, 1, e.start_xy_m, tuple(np.array(e.end_xy_m) * 1.5 / radius))
                      for e in pushes]  # fmt: skip
            radius = 1.5
        active = []
        if rng.random() < 0.7:
            j = int(rng.integers(len(ids)))
            v = tuple(rng.normal(0, 0.3, 2)) if rng.random() < 0.8 else (0.0, 0.0)
            start = tuple(xy[j] + rng.normal(0, 0.2 * radius, 2))
            active.append(ActivePush(ids[j], cols[j], 0, start, tuple(xy[j]), v))
            if rng.random() < 0.2:  # an active box the tracker does not hold, pushed faster
                pos = tuple(rng.uniform(-0.8, 0.8, 2) * radius)
                active.append(ActivePush(999, COLORS[k % 3], 0, (0.0, 0.0), pos, (2.0, -1.0)))
        if rng.random() < 0.3:
            j = int(rng.integers(len(ids)))
            if pushes and pushes[-1].track_id in ids and rng.random() < 0.4:  # another stroke of the last box
                j = ids.index(pushes[-1].track_id)
            pushes.append(PushEvent(ids[j], cols[j], 0, 1, (0.0, 0.0), tuple(float(c) for c in xy[j])))
        v_tracks = rng.normal(0, 0.2, xy.shape)
        out.append(snap(xy, cols, pushes=pushes, active=active, t_s=t_s, radius_m=radius, v=v_tracks, ids=ids))
    return out


REFERENCE_PARAMS = [
    FeatureParams(feature_set="S+D+I+P"),
    FeatureParams(feature_set="S+D+I", delta_w_s=1.0, last_pushes=6, max_boxes_per_color=3),
    FeatureParams(feature_set="D+I+P", eps_group_r=0.5, eps_wall_r=0.3, eps_line_r=0.2, last_pushes=3),
    FeatureParams(feature_set="P", delta_w_s=0.0),
    FeatureParams(feature_set="S+D+I+P", join_strokes=False),
]


@pytest.mark.parametrize("params", REFERENCE_PARAMS, ids=lambda p: f"{p.feature_set}-join{int(p.join_strokes)}")
def test_step_matches_reference_on_random_sequences(params):
    rng = np.random.default_rng(11)
    for _ in range(8):
        fast, ref = FeatureExtractor(params), ReferenceExtractor(params)
        for s in random_scene_sequence(rng, 30):
            np.testing.assert_allclose(fast.step(s).values, ref.step(s), rtol=0, atol=1e-9)


def test_caches_do_not_change_values():
    # One extractor over a sequence against a fresh one per snapshot (the D block needs history).
    params = FeatureParams(feature_set="S+D+I+P", delta_w_s=0.0)  # no D block: no history
    long_lived = FeatureExtractor(params)
    for s in random_scene_sequence(np.random.default_rng(5), 120):
        np.testing.assert_array_equal(long_lived.step(s).values, FeatureExtractor(params).step(s).values)


def test_push_cache_follows_the_arena_scale():
    xy = [[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]]
    pushes = [push(0, "red", (0.9, 0.0))]
    fe = FeatureExtractor(FeatureParams(feature_set="S+I"))
    near_wall = values_by_name(fe, snap(xy, COLORS, pushes=pushes, radius_m=1.0))
    far_from_wall = values_by_name(fe, snap(xy, COLORS, pushes=pushes, radius_m=2.0, t_s=1.0))
    assert (near_wall["f5_wall_last1"], far_from_wall["f5_wall_last1"]) == (1.0, 0.0)


@pytest.mark.parametrize("stretch", [1.0 + 1e-9, 1.005, 1.02, 1.5, 20.0])
def test_line_of_the_other_boxes_from_nearly_round_to_thin(stretch):
    # The other boxes' line comes from the all-box fit minus the moving box, or from a refit when
    # the rest is nearly isotropic: every case must match a fit of the other boxes alone.
    ang = np.linspace(0, 2 * np.pi, 6, endpoint=False) + 0.3
    others = np.column_stack((0.3 * stretch * np.cos(ang), 0.3 * np.sin(ang))) @ np.array([[0.8, 0.6], [-0.6, 0.8]])
    xy = np.vstack([others + [0.1, -0.05], [[0.35, 0.45]]])
    cols = ["red", "green", "blue"] * 2 + ["red"]
    v, start = np.array([0.2, -0.1]), np.array([0.5, 0.6])
    p = FeatureParams()
    got = dict(zip(PROGRESS_NAMES, progress_features(xy, ci(cols), 6, v, start, np.zeros((0, 2)), p), strict=True))
    want = dict(zip(PROGRESS_NAMES, ref_progress(xy, ci(cols), 6, v, start, np.zeros((0, 2)), p), strict=True))
    if stretch - 1.0 < 1e-6:  # isotropic: any line through the centroid; only the distance's bound is defined
        assert got["p_line_dist_r"] <= np.linalg.norm(xy[6] - xy[:6].mean(axis=0)) + 1e-12
    else:
        for name in ("p_cos_line", "p_line_dist_r", "p_gain_line_r"):
            assert got[name] == pytest.approx(want[name], abs=1e-9), name


def test_grouping_threshold_follows_the_box_side():
    p = FeatureParams()
    assert p.for_box_side(0.15, 1.5).eps_group_r == pytest.approx(p.eps_group_sides * 0.1)
    # Same boxes in an arena twice as large: the same threshold in metres, half in arena radii.
    assert p.for_box_side(0.15, 3.0).eps_group_r == pytest.approx(p.eps_group_sides * 0.05)
    assert p.for_box_side(None, 1.5) is p
    off = FeatureParams(eps_group_sides=0.0)
    assert off.for_box_side(0.15, 1.5).eps_group_r == off.eps_group_r
    with pytest.raises(ConfigError, match="eps_group_sides"):
        FeatureParams(eps_group_sides=0.5)


def test_loose_grouping_tier_scales_with_the_grouping_threshold():
    p = FeatureParams().for_box_side(0.15, 1.5)
    th = FeatureExtractor(p)._evidence.th
    assert th.eps_group_r == p.eps_group_r
    assert th.eps_loose_group_r == pytest.approx(p.loose_group_factor * p.eps_group_r)
    assert th.loose_separation == p.loose_group_separation
    assert (th.even_separation, th.even_spread) == (p.even_group_separation, p.even_group_spread)
    bad_values = (
        ("loose_group_factor", 0.9),
        ("loose_group_factor", 6.0),
        ("loose_group_separation", 1.0),
        ("even_group_separation", 1.0),
        ("even_group_separation", p.loose_group_separation + 0.5),  # looser than the uneven tier
        ("even_group_spread", 0.9),
    )
    for key, bad in bad_values:
        with pytest.raises(ConfigError, match=key):
            FeatureParams(**{key: bad})
    assert FeatureParams(even_group_separation=0.0).even_group_separation == 0.0  # off


def test_wall_and_line_thresholds_grow_only_for_large_boxes():
    p = FeatureParams()
    # Boxes under 9 % of the diameter (here 8.7 %, 0.173 r): the thresholds in arena radii hold.
    small = p.for_box_side(0.26, 1.5)
    assert (small.eps_wall_r, small.eps_line_r) == (p.eps_wall_r, p.eps_line_r)
    # 13 % (0.26 r): a box turned 45 degrees against the wall has its centre 0.18 r in.
    large = p.for_box_side(0.39, 1.5)
    assert large.eps_wall_r == pytest.approx(p.eps_wall_sides * 0.26) and large.eps_wall_r > 0.18
    assert large.eps_line_r == pytest.approx(p.eps_line_sides * 0.26)
    off = FeatureParams(eps_wall_sides=0.0, eps_line_sides=0.0).for_box_side(0.39, 1.5)
    assert (off.eps_wall_r, off.eps_line_r) == (p.eps_wall_r, p.eps_line_r)
    with pytest.raises(ConfigError, match="eps_wall_sides"):
        FeatureParams(eps_wall_sides=-1.0)


def test_downstream_features_use_the_box_side():
    from pipeline.config import PipelineConfig
    from pipeline.downstream import DownstreamStages

    config = PipelineConfig.defaults()
    sized = DownstreamStages(config, arena_radius_m=1.5, box_side_m=0.12)
    assert sized.features.params.eps_group_r == pytest.approx(config.features.eps_group_sides * 0.08)
    assert DownstreamStages(config, arena_radius_m=1.5).features.params.eps_group_r == config.features.eps_group_r
    # Two boxes of one colour 0.2 r apart: beside each other for boxes of 0.17 r, not for 0.1 r boxes.
    from pipeline.records import SceneSnapshot

    snap = SceneSnapshot(
        t_ns=0, track_ids=(0, 1, 2), colors=("red", "red", "blue"),
        xy_m=np.array([[0.0, 0.0], [0.3, 0.0], [-0.9, 0.6]]), v_mps=np.zeros((3, 2)),
        pushes=(), active=(), arena_radius_m=1.5,
    )
    config = config.replace(features=FeatureParams(feature_set="S+D+I"))
    col = DownstreamStages(config, arena_radius_m=1.5).features.names.index("f4_group_red_k2")
    big = DownstreamStages(config, arena_radius_m=1.5, box_side_m=0.25).features.step(snap).values[col]
    small = DownstreamStages(config, arena_radius_m=1.5, box_side_m=0.15).features.step(snap).values[col]
    assert (big, small) == (1.0, 0.0)
