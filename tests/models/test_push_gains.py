"""The push-gain block: per-distance gains toward each goal, from the latest and the recent pushes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.features import FeatureExtractor, FeatureParams
from models.push_gains import GAIN_KINDS, GAIN_NAMES, RECENT_PUSHES, PushGains, moments, push_gain, spread_ratio
from pipeline.records import COLORS, NS_PER_S, ActivePush, PushEvent, SceneSnapshot

WALL, LIKE, LINE, UNLIKE = (GAIN_KINDS.index(k) for k in ("wall", "like", "line", "unlike"))
R_M = 1.5


def _snapshot(t_s, xy_r, colors, pushes=(), active=(), radius_m=R_M):
    xy_m = np.asarray(xy_r, dtype=float) * radius_m
    n = len(colors)
    return SceneSnapshot(
        int(t_s * NS_PER_S), tuple(range(n)), tuple(colors), xy_m, np.zeros((n, 2)), pushes, active, radius_m
    )


def _push(track_id, color, t0_s, start_r, end_r, radius_m=R_M):
    start = (start_r[0] * radius_m, start_r[1] * radius_m)
    end = (end_r[0] * radius_m, end_r[1] * radius_m)
    return PushEvent(track_id, color, int(t0_s * NS_PER_S), int((t0_s + 2) * NS_PER_S), start, end)


def _gains(snapshot):
    xy = snapshot.xy_m / snapshot.arena_radius_m
    cs = [COLORS.index(c) for c in snapshot.colors]
    return dict(zip(GAIN_NAMES, PushGains().step(snapshot, xy[:, 0].tolist(), xy[:, 1].tolist(), cs), strict=True))


def _ratio(xs, ys):
    return spread_ratio(moments(xs, ys, range(len(xs))))


def test_spread_ratio_is_zero_on_a_line_and_one_for_a_square():
    assert _ratio([0.0, 0.1, 0.2, 0.3], [0.0, 0.1, 0.2, 0.3]) == pytest.approx(0.0, abs=1e-6)
    assert _ratio([0.0, 1.0, 1.0, 0.0], [0.0, 0.0, 1.0, 1.0]) == pytest.approx(1.0)
    assert _ratio([0.5, 0.5], [0.2, 0.2]) == 1.0  # equal points: no direction
    # An elongated cloud: the ratio of the principal axes' spreads.
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 2)) * [0.4, 0.1]
    c, s = np.cos(0.7), np.sin(0.7)
    pts = pts @ np.array([[c, s], [-s, c]]) + [0.2, -0.1]
    eig = np.linalg.eigvalsh(np.cov(pts.T))
    assert _ratio(pts[:, 0].tolist(), pts[:, 1].tolist()) == pytest.approx(np.sqrt(eig[0] / eig[1]))


def test_a_push_straight_to_the_wall_gains_one_toward_the_wall():
    xs, ys, cs = [0.0, -0.5], [0.5, -0.5], [0, 1]
    length, g = push_gain((0.2, 0.0), (0.9, 0.0), 0, xs, ys, cs, line_reference=None)
    assert length == pytest.approx(0.7)
    assert g[WALL] == pytest.approx(1.0)
    assert g[LINE] == 0.0  # no reference boxes


def test_a_push_onto_a_like_box_away_from_another_colour_gains_toward_like_only():
    # Box 0 (red) at the origin, box 1 (green) behind the pushed red box, which comes straight at box 0.
    xs, ys, cs = [0.0, 0.9], [0.0, 0.3], [0, 1]
    _, g = push_gain((0.6, 0.0), (0.15, 0.0), 0, xs, ys, cs, line_reference=None)
    assert g[LIKE] == pytest.approx(1.0)
    assert g[UNLIKE] < -0.5


def test_joining_a_cluster_is_no_line_gain_but_extending_a_row_is():
    row = [0, 1, 2]
    xs, ys, cs = [0.0, 0.15, 0.30], [0.0, 0.0, 0.0], [0, 1, 2]
    # From off the row to its end, in line: the four boxes then lie on one line.
    _, extend = push_gain((0.45, 0.5), (0.45, 0.0), 0, xs, ys, cs, line_reference=moments(xs, ys, row))
    assert extend[LINE] > 0.3
    # A round cluster: a box pushed into it comes closer to any line through it, not to a line of them all.
    cx, cy = [0.0, 0.15, 0.075], [0.0, 0.0, 0.13]
    _, join = push_gain((0.075, 0.7), (0.075, -0.13), 0, cx, cy, cs, line_reference=moments(cx, cy, row))
    assert join[LIKE] > 0.5
    assert join[LINE] <= 0.0


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7), st.integers(0, 2)), min_size=1, max_size=8),
    st.tuples(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7)),
    st.tuples(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7)),
    st.integers(0, 2),
)
def test_every_gain_lies_in_minus_one_to_one(boxes, start, end, color):
    xs, ys, cs = ([b[k] for b in boxes] for k in range(3))
    idx = list(range(len(boxes)))
    out = push_gain(start, end, color, xs, ys, cs, line_reference=moments(xs, ys, idx[:4]))
    if math.hypot(end[0] - start[0], end[1] - start[1]) < 1e-3:
        assert out is None
        return
    _, g = out
    assert all(-1.0 - 1e-9 <= v <= 1.0 + 1e-9 for v in g)


def test_gains_do_not_depend_on_the_arena_size_or_the_stroke_length():
    colors = ("red", "red", "green")
    # A radial push toward the wall and a red box: the whole way, or stopped half way.
    target = (0.95, 0.0)
    for end in ((0.8, 0.0), (0.5, 0.0)):
        boxes = [target, end, (-0.5, 0.2)]
        g = _gains(_snapshot(10.0, boxes, colors, pushes=(_push(1, "red", 1.0, (0.2, 0.0), end),)))
        assert g["gain_last_wall"] == pytest.approx(1.0) and g["gain_last_like"] == pytest.approx(1.0)
    # Any push, the same layout in a 0.8 m and a 2.0 m arena.
    boxes = [(0.0, 0.0), (0.5, 0.5), (-0.5, 0.2)]
    by_radius = [
        _gains(_snapshot(10.0, boxes, colors, pushes=(_push(1, "red", 1.0, (0.7, 0.0), (0.5, 0.5), r),), radius_m=r))
        for r in (0.8, 2.0)
    ]
    assert by_radius[0] == pytest.approx(by_radius[1])
    assert any(v != 0.0 for v in by_radius[0].values())


def test_latest_is_the_push_in_progress_and_recent_weighs_the_last_pushes_by_length():
    colors = ("red", "green", "blue", "red")
    boxes = [(0.0, 0.0), (0.9, 0.0), (0.0, -0.9), (0.1, 0.0)]
    done = (
        _push(1, "green", 1.0, (0.3, 0.0), (0.9, 0.0)),  # 0.6 r straight to the wall
        _push(2, "blue", 4.0, (0.0, -0.6), (0.0, -0.9)),  # 0.3 r straight to the wall
    )
    moving = ActivePush(3, "red", int(8.0 * NS_PER_S), (0.6 * R_M, 0.0), (0.1 * R_M, 0.0), (-0.2, 0.0))
    g = _gains(_snapshot(9.0, boxes, colors, pushes=done, active=(moving,)))
    assert g["gain_last_wall"] == pytest.approx(-1.0)  # the red box moves straight in, away from the wall
    assert g["gain_last_like"] == pytest.approx(1.0)  # ... straight at the other red box
    # Lengths 0.6, 0.3 and 0.5 r with wall gains 1, 1 and -1 per metre.
    assert g["gain_recent_wall"] == pytest.approx((0.6 + 0.3 - 0.5) / 1.4)
    # Only the last RECENT_PUSHES are measured: a push before them changes no gain but the line
    # entries' (its box is one of the boxes the line is judged against).
    older = _push(0, "red", 0.0, (0.5, 0.5), (0.0, 0.0))
    assert RECENT_PUSHES == 3
    with_older = _gains(_snapshot(9.0, boxes, colors, pushes=(older, *done), active=(moving,)))
    assert {k: v for k, v in with_older.items() if "line" not in k} == {k: v for k, v in g.items() if "line" not in k}


def test_no_push_gives_zeros_and_a_sub_millimetre_push_is_left_out():
    colors = ("red", "green")
    boxes = [(0.0, 0.0), (0.5, 0.0)]
    assert set(_gains(_snapshot(1.0, boxes, colors)).values()) == {0.0}
    tiny = _push(1, "green", 0.0, (0.5, 0.0), (0.5 + 1e-4, 0.0))
    assert set(_gains(_snapshot(3.0, boxes, colors, pushes=(tiny,))).values()) == {0.0}


def test_the_block_is_the_tail_of_the_default_vector():
    fe = FeatureExtractor(FeatureParams())
    assert "G" in FeatureParams().blocks and fe.names[-len(GAIN_NAMES) :] == list(GAIN_NAMES)
    colors = ("red", "green", "blue")
    boxes = [(0.0, 0.0), (0.9, 0.0), (-0.5, 0.3)]
    snap = _snapshot(5.0, boxes, colors, pushes=(_push(1, "green", 1.0, (0.3, 0.0), (0.9, 0.0)),))
    values = fe.step(snap).values
    assert values[-len(GAIN_NAMES) :].tolist() == list(_gains(snap).values())
