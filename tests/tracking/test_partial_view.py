"""Partial views: the centres a square of the box's side holding the view can have, and the tracker
measuring a partly hidden box there instead of at the visible part's centroid."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.records import Detection, PartialView, s_to_ns
from tracking.box_tracker import BoxTracker, TrackerParams
from tracking.partial_view import _U, _V, nearest_centre

SIDE_M = 0.15
FPS = 15.0
# The extent the detector allows beyond the side: >= 7.5 % (1.5 px on <= 20 px); the angle steps need 3.4 %.
SLACK = 1.05


def square_corners(centre, side: float, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    u, v = np.array([c, s]), np.array([-s, c])
    h = side / 2.0
    return np.array([centre + a * h * u + b * h * v for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def clip(poly: np.ndarray, normal, offset: float) -> np.ndarray:
    """The part of a convex polygon where p . normal <= offset (Sutherland-Hodgman, one edge)."""
    normal = np.asarray(normal, dtype=float)
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        da, db = a @ normal - offset, b @ normal - offset
        if da <= 0:
            out.append(a)
        if da * db < 0:
            out.append(a + (b - a) * da / (da - db))
    return np.array(out)


def view(poly: np.ndarray, side: float = SIDE_M) -> PartialView:
    return PartialView(tuple((float(x), float(y)) for x, y in poly), SLACK * side)


def holds(result, poly: np.ndarray, side: float) -> bool:
    """Whether a square of extent `side` centred at `result` holds `poly` at one of the angle steps."""
    d = poly - np.asarray(result)
    pu, pv = d @ _U, d @ _V
    half = side / 2.0 + 1e-9
    return bool(((np.abs(pu).max(axis=0) <= half) & (np.abs(pv).max(axis=0) <= half)).any())


@pytest.mark.parametrize("angle_deg", [0.0, 17.0, 45.0, 80.0])
def test_a_whole_box_admits_only_its_own_centre(angle_deg):
    centre = np.array([0.3, -0.2])
    poly = square_corners(centre, SIDE_M, math.radians(angle_deg))
    for ref in ((0.3, -0.2), (1.0, 1.0), (-0.5, 0.1)):
        got = nearest_centre(view(poly), ref)
        assert got is not None
        # Within the extent's slack of the centre, whatever the reference.
        assert math.dist(got, centre) < (SLACK - 1.0) * SIDE_M


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 60.0])
def test_half_hidden_box_from_the_hidden_side_is_placed_at_its_centre(angle_deg):
    a = math.radians(angle_deg)
    centre = np.array([0.1, 0.4])
    u = np.array([math.cos(a), math.sin(a)])
    # The -u half is hidden: what shows is the +u half, its centroid a quarter side off.
    poly = clip(square_corners(centre, SIDE_M, a), -u, -(centre @ u))
    centroid = poly.mean(axis=0)
    assert math.dist(centroid, centre) > 0.2 * SIDE_M
    # Seen last where it was (or anywhere on the hidden side): measured there.
    for ref in (centre, centre - 0.5 * SIDE_M * u, centre - 3.0 * SIDE_M * u):
        got = nearest_centre(view(poly), tuple(ref))
        assert math.dist(got, centre) < (SLACK - 1.0) * SIDE_M
    # The view alone cannot tell which half is hidden: from the centroid it stays there.
    assert math.dist(nearest_centre(view(poly), tuple(centroid)), centroid) < 1e-9


def test_a_view_longer_than_a_box_admits_no_centre():
    long = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.1], [0.0, 0.1]])
    assert nearest_centre(view(long), (0.15, 0.05)) is None


@settings(max_examples=200, deadline=None)
@given(
    angle=st.floats(0.0, math.pi),
    cut_angle=st.floats(0.0, 2 * math.pi),
    cut_at=st.floats(-0.4, 0.45),
    ref=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
)
def test_the_centre_found_holds_the_view_and_is_no_farther_than_the_true_one(angle, cut_angle, cut_at, ref):
    centre = np.array([0.05, -0.02])
    normal = np.array([math.cos(cut_angle), math.sin(cut_angle)])
    poly = clip(square_corners(centre, SIDE_M, angle), normal, centre @ normal + cut_at * SIDE_M)
    got = nearest_centre(view(poly), ref)
    assert got is not None
    assert holds(got, poly, SLACK * SIDE_M)
    # The true centre is among those allowed (up to the angle steps' slack), so the nearest allowed
    # one is at most as far from the reference.
    assert math.dist(got, ref) <= math.dist(centre, ref) + 1e-9


def partial_detection(frame: int, centre: np.ndarray, angle: float, cover_normal, cover_at: float) -> Detection:
    """A red box whose part beyond `cover_at` along `cover_normal` (metres from its centre) is hidden."""
    normal = np.asarray(cover_normal, dtype=float)
    full = square_corners(centre, SIDE_M, angle)
    poly = clip(full, normal, centre @ normal + cover_at) if cover_at < 0.75 * SIDE_M else full
    area = 0.5 * abs(np.dot(poly[:, 0], np.roll(poly[:, 1], 1)) - np.dot(poly[:, 1], np.roll(poly[:, 0], 1)))
    frac = area / SIDE_M**2
    # The visible part's centroid (of the polygon's vertices: close enough for a convex cut square).
    z = poly.mean(axis=0) if frac < 0.999 else centre
    return Detection(
        frame=frame, t_ns=s_to_ns(frame / FPS), color="red", xy_px=(float(z[0] * 100), float(z[1] * 100)),
        xy_m=(float(z[0]), float(z[1])), area_px=float(frac * 225.0),
        partial=view(poly) if frac < 0.9 else None,
    )


def far_green(frame: int) -> Detection:
    return Detection(frame=frame, t_ns=s_to_ns(frame / FPS), color="green", xy_px=(-60.0, -40.0),
                     xy_m=(-0.6, -0.4), area_px=225.0)


def track_red(frames: list[list[Detection]], **params) -> np.ndarray:
    tracker = BoxTracker(TrackerParams(counts_per_color={"red": 1, "green": 1}, box_side_m=SIDE_M, **params))
    out = []
    for f, dets in enumerate(frames):
        (red,) = [tr for tr in tracker.update(dets, frame=f, t_ns=s_to_ns(f / FPS)) if tr.color == "red"]
        out.append(red.xy_m)
    return np.array(out)


def walked_across(angle: float) -> tuple[np.ndarray, list[list[Detection]], np.ndarray]:
    """A red box at rest, seen whole for 2 s, then crossed by the person's edge along +x over 3 s (the
    cover coming from -x: hiding its left part, then all but its right strip, then, having passed,
    the cover recedes from the right), then whole again."""
    centre = np.array([0.2, 0.1])
    n_whole, n_cross = int(2 * FPS), int(3 * FPS)
    frames, cover = [], []
    for f in range(n_whole + n_cross + n_whole):
        k = f - n_whole
        if 0 <= k < n_cross:
            phase = k / n_cross
            # Hidden: x below `edge` while arriving (phase < 0.5), x above it while leaving.
            if phase < 0.5:
                edge = -0.45 * SIDE_M + 0.9 * SIDE_M * (phase / 0.5) * 0.7
                det = partial_detection(f, centre, angle, (-1.0, 0.0), -edge)
            else:
                edge = 0.45 * SIDE_M - 0.9 * SIDE_M * ((1 - phase) / 0.5) * 0.7
                det = partial_detection(f, centre, angle, (1.0, 0.0), edge)
            cover.append(True)
        else:
            det = partial_detection(f, centre, angle, (1.0, 0.0), 10.0)
            cover.append(False)
        frames.append([det, far_green(f)])
    return centre, frames, np.array(cover)


@pytest.mark.parametrize("angle_deg", [0.0, 25.0])
def test_box_the_person_walks_across_stays_where_it_stands(angle_deg):
    centre, frames, cover = walked_across(math.radians(angle_deg))
    err = np.hypot(*(track_red(frames) - centre).T)
    assert err[cover].max() < 0.06 * SIDE_M


@pytest.mark.parametrize("angle_deg", [0.0, 20.0])
def test_box_pushed_with_the_person_behind_it_is_followed_at_its_centre(angle_deg):
    """The hands hide the box's trailing 40 % from the push's start until 2 s after it stops: the
    visible part's centroid runs 0.2 side ahead of the centre all along."""
    start, n_rest, n_push, n_after = np.array([-0.3, 0.0]), int(2 * FPS), int(3 * FPS), int(2 * FPS)
    frames, truth, covered = [], [], []
    for f in range(2 * n_rest + n_push + n_after):
        k = min(max(f - n_rest, 0), n_push)
        centre = start + np.array([0.5 * k / n_push, 0.0])
        hidden = 0 < f - n_rest < n_push + n_after
        det = partial_detection(f, centre, math.radians(angle_deg), (-1.0, 0.0), 0.1 * SIDE_M if hidden else 10.0)
        frames.append([det, far_green(f)])
        truth.append(centre)
        covered.append(hidden)
    truth, covered = np.array(truth), np.array(covered)
    # Settled into the push (the filter's lag as it starts aside), and at rest under the hands.
    steady = covered & (np.arange(len(truth)) > n_rest + FPS)
    err = np.hypot(*(track_red(frames) - truth).T)
    assert err[steady].max() < 0.1 * SIDE_M
    # At the centroid instead, the box would come to rest (and stay, held) a fifth of a side ahead.
    plain = np.hypot(*(track_red(frames, use_partial_views=False) - truth).T)
    assert plain[steady].max() > 0.15 * SIDE_M


@pytest.mark.parametrize(("key", "value"), [("partial_view_std_sides", 0.0), ("use_partial_views", 1)])
def test_partial_view_settings_are_checked(key, value):
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match=key):
        TrackerParams(**{key: value})


def test_a_box_reacquired_far_away_is_not_drawn_back_toward_where_it_was():
    """Seen whole at A, hidden 2 s, found again 1 m off at B with 45 % of it hidden on the side away
    from A: its old measurement says nothing about it now (re-acquisition forgets it), so its partial
    views are completed from its new estimate, not toward A."""
    a, b = np.array([-0.5, 0.0]), np.array([0.5, 0.0])
    frames = []
    for f in range(int(8 * FPS)):
        t = f / FPS
        if t < 2.0:
            dets = [partial_detection(f, a, 0.0, (1.0, 0.0), 10.0)]
        elif t < 4.0:
            dets = []
        else:
            dets = [partial_detection(f, b, 0.0, (1.0, 0.0), 0.05 * SIDE_M)]
        frames.append(dets + [far_green(f)])
    got = track_red(frames)
    late = np.arange(len(frames)) >= int(6 * FPS)
    centroid_err = math.dist(frames[-1][0].xy_m, b)
    err = np.hypot(*(got[late] - b).T)
    assert err.max() <= centroid_err + 0.02 * SIDE_M
