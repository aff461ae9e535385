"""Arena calibration on hand-drawn and rendered frames with known floor circles."""

from __future__ import annotations

import dataclasses
import warnings

import cv2
import numpy as np
import pytest

from pipeline.errors import ConfigError, InputError
from tracking.arena import ArenaParams, arena_from_override, calibrate_arena

SHIFT = 4  # fixed-point bits for sub-pixel OpenCV drawing


def draw_arena(
    size: tuple[int, int],
    circle: tuple[float, float, float],
    *,
    floor_bgr: tuple[int, int, int] = (172, 178, 184),
    wall_bgr: tuple[int, int, int] = (80, 84, 88),
    outside_bgr: tuple[int, int, int] = (40, 70, 50),
    wall_r: float = 0.04,
    gradient: float = 0.25,
    noise_std: float = 4.0,
    seed: int = 0,
) -> np.ndarray:
    """(H,W,3) uint8 frame: background, wall ring, floor disk, a linear light ramp and noise."""
    w, h = size
    cx, cy, r = circle
    one = 1 << SHIFT
    img = np.empty((h, w, 3), np.float32)
    img[:] = outside_bgr
    c = (round(cx * one), round(cy * one))
    cv2.circle(img, c, round(r * (1 + wall_r) * one), wall_bgr, -1, cv2.LINE_AA, SHIFT)
    cv2.circle(img, c, round(r * one), floor_bgr, -1, cv2.LINE_AA, SHIFT)
    ramp = np.linspace(-1.0, 1.0, w, dtype=np.float32)[None, :, None]
    img *= 1.0 + gradient * ramp
    img += np.random.default_rng(seed).normal(0.0, noise_std, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def assert_close(cal, circle: tuple[float, float, float], tol_r: float = 0.01) -> None:
    cx, cy, r = circle
    err = np.array([cal.cx_px - cx, cal.cy_px - cy, cal.r_px - r]) / r
    assert np.all(np.abs(err) < tol_r), f"calibration error / radius = {err}"


@pytest.mark.parametrize(
    "size, circle",
    [
        ((320, 240), (160.0, 120.0, 0.42 * 240)),
        ((320, 240), (200.0, 110.0, 0.3 * 240)),
        ((640, 480), (280.5, 250.2, 0.45 * 480)),
        ((1280, 720), (700.0, 340.0, 0.35 * 720)),
        ((1920, 1080), (900.0, 560.0, 0.5 * 1080 - 12)),
    ],
)
def test_hand_drawn_circle_found_within_one_percent(size, circle):
    cal = calibrate_arena([draw_arena(size, circle)], radius_m=1.5)
    assert_close(cal, circle)
    assert cal.radius_m == 1.5


@pytest.mark.parametrize(
    "floor_bgr, wall_bgr",
    [((150, 190, 210), (235, 238, 240)), ((128, 128, 128), (92, 92, 92))],
    ids=["beige-floor-light-wall", "grey-floor-dark-wall"],
)
def test_light_or_dark_wall_and_jpeg(floor_bgr, wall_bgr):
    circle = (330.0, 236.0, 170.0)
    img = draw_arena((640, 480), circle, floor_bgr=floor_bgr, wall_bgr=wall_bgr)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 50])
    assert ok
    cal = calibrate_arena([cv2.imdecode(buf, cv2.IMREAD_COLOR)], radius_m=2.0)
    assert_close(cal, circle)


def test_median_of_frames_removes_a_moving_person_and_boxes_by_the_wall():
    size, circle = (640, 480), (320.0, 240.0, 190.0)
    cx, cy, r = circle
    frames = []
    for k in range(7):
        img = draw_arena(size, circle, seed=k)
        # Boxes against the wall break the edge on a few rays; the fit must treat them as outliers.
        for ang in (0.3, 2.0, 4.1):
            pts = cv2.boxPoints(((cx + 0.9 * r * np.cos(ang), cy + 0.9 * r * np.sin(ang)), (24, 24), 30))
            cv2.fillConvexPoly(img, pts.astype(np.int32), (40, 40, 200))
        # A dark person walking along the wall, different place in each frame.
        a = 2 * np.pi * k / 7
        cv2.ellipse(
            img, (int(cx + 0.95 * r * np.cos(a)), int(cy + 0.95 * r * np.sin(a))), (40, 28), 0, 0, 360, (60, 60, 60), -1
        )
        frames.append(img)
    assert_close(calibrate_arena(frames, radius_m=1.5), circle)


@pytest.mark.parametrize(
    "size, offset, radius_h",
    [((320, 240), (0.0, 0.0), 0.42), ((960, 540), (0.25, 0.05), 0.4), ((1920, 1080), (-0.3, 0.0), 0.3)],
)
def test_rendered_arena(size, offset, radius_h):
    render = pytest.importorskip("recordings.render")
    truth = _still_truth()
    params = render.RenderParams(arena_radius_frac_h=radius_h, arena_center_offset_frac=offset, light_gradient=0.25)
    ren = render.SceneRenderer(truth, size=size, params=params, seed=3)
    cal = calibrate_arena([ren.render(k) for k in range(truth.n_frames)], radius_m=truth.arena_radius_m)
    assert_close(cal, ren.arena_px)


def _still_truth():
    from recordings.truth import BoxSpec, GoalSegment, SceneTruth

    n, t = 6, 5
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    xy = np.column_stack((0.6 * np.cos(ang), 0.6 * np.sin(ang)))
    person = np.array([[0.9 * np.cos(a), 0.9 * np.sin(a)] for a in np.linspace(0, 2 * np.pi, t, endpoint=False)])
    return SceneTruth(
        seed=0,
        rate_hz=10.0,
        arena_radius_m=1.5,
        wall_thickness_m=0.06,
        boxes=[BoxSpec(i, ("red", "green", "blue")[i % 3], 0.2) for i in range(n)],
        t_s=np.arange(t) / 10.0,
        box_xy_m=np.repeat(xy[None], t, axis=0),
        box_angle_rad=np.zeros((t, n)),
        person_xy_m=person,
        person_heading_rad=np.zeros(t),
        person_target_box=np.full(t, -1),
        pushing=np.zeros(t, bool),
        goal_index=np.zeros(t, int),
        goal_segments=[GoalSegment("to-line", 0.0, 0.4, 0.0)],
        pushes=[],
    )


@pytest.mark.parametrize(
    "frame",
    [
        np.full((480, 640, 3), 128, np.uint8),
        np.random.default_rng(0).integers(0, 256, (480, 640, 3)).astype(np.uint8),
        # A dark blob too small to be an arena, on a plain floor.
        cv2.circle(np.full((480, 640, 3), 170, np.uint8), (320, 240), 30, (60, 60, 60), -1),
    ],
    ids=["uniform", "noise", "small-disk"],
)
def test_no_arena_raises_input_error_with_hint(frame):
    with pytest.raises(InputError, match=r"no arena circle found.*--arena-px CX,CY,R"):
        calibrate_arena([frame], radius_m=1.5)


def test_bad_inputs():
    with pytest.raises(InputError):
        calibrate_arena([], radius_m=1.5)
    with pytest.raises(InputError):
        calibrate_arena([np.zeros((10, 10, 3), np.uint8), np.zeros((12, 10, 3), np.uint8)], radius_m=1.5)
    with pytest.raises(InputError):
        calibrate_arena([np.zeros((240, 320, 3), np.uint8)], radius_m=0.0)


def test_override_and_params_validation():
    cal = arena_from_override(100, 80, 50, radius_m=2.0)
    assert (cal.cx_px, cal.cy_px, cal.r_px, cal.m_per_px) == (100.0, 80.0, 50.0, 0.04)
    with pytest.raises(InputError):
        arena_from_override(100, 80, 0, radius_m=2.0)
    with pytest.raises(ConfigError, match="min_inlier_frac"):
        ArenaParams(min_inlier_frac=0.0)
    with pytest.raises(ConfigError, match="max_radius_h"):
        dataclasses.replace(ArenaParams(), max_radius_h=0.1)


def test_candidate_with_rays_wholly_outside_the_frame_warns_nothing():
    # A Hough candidate near the frame's edge casts rays whose inner part lies outside the image:
    # those rays give no edge point, and numpy's all-NaN warnings must not reach the user.
    from tracking.arena import _ray_edges

    frame = draw_arena((800, 600), (400.0, 300.0, 250.0))
    lab = cv2.cvtColor(frame.astype(np.float32) / 255.0, cv2.COLOR_BGR2LAB)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pts = _ray_edges(lab, 692.0, 212.0, 378.0, ArenaParams())
    assert pts.ndim == 2 and pts.shape[1] == 2


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_row_quantiles_equal_numpys_value_for_value(dtype):
    from tracking.arena import nan_quantile_rows

    rng = np.random.default_rng(5)
    for _ in range(100):
        a = (rng.normal(size=(int(rng.integers(1, 40)), int(rng.integers(1, 30)))) * 10).astype(dtype)
        a[rng.random(a.shape) < rng.random()] = np.nan
        a[0] = np.nan  # a row with no value
        for q in (0.8, 0.5, 0.1, 1.0, 0.0):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                want = np.nanquantile(a, q, axis=1)
            got = nan_quantile_rows(a, q)
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
