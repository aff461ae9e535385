"""Box detection on hand-drawn and rendered frames with known box positions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pipeline.errors import ConfigError
from pipeline.records import ArenaCalibration
from tracking.arena import arena_from_override
from tracking.detection import BoxDetector, ColorClass, DetectionParams, default_colors
from tracking.partial_view import nearest_centre

SHIFT = 4
ONE = 1 << SHIFT
BGR = {"red": (40, 36, 205), "green": (50, 175, 45), "blue": (190, 70, 35)}


def hsv_bgr(h_deg: float, s: float, v: float) -> tuple[int, int, int]:
    px = np.uint8([[[round(h_deg / 2) % 180, round(s * 255), round(v * 255)]]])
    b, g, r = cv2.cvtColor(px, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def square(x: float, y: float, side: float, angle_deg: float) -> np.ndarray:
    """(4,2) fixed-point corners of a rotated square."""
    return np.round(cv2.boxPoints(((x, y), (side, side), angle_deg)) * ONE).astype(np.int32)


def draw(
    size: tuple[int, int],
    arena: tuple[float, float, float],
    boxes: list[tuple[str, float, float, float, float]],
    *,
    person: tuple[float, float, float] | None = None,
    arms_to: tuple[float, float] | None = None,
    skin_bgr: tuple[int, int, int] = (120, 160, 210),
    gradient: float = 0.25,
    noise_std: float = 4.0,
    outline_px: int = 1,
    jpeg_quality: int | None = 60,
    seed: int = 0,
    floor_bgr: tuple[int, int, int] = (170, 178, 186),
) -> np.ndarray:
    """(H,W,3) uint8 overhead frame.

    boxes: (colour, x_px, y_px, side_px, angle_deg); person: (x_px, y_px, shoulder width px),
    drawn over the boxes as a grey shirt ellipse, a dark head and two arms to `arms_to`.
    """
    w, h = size
    cx, cy, r = arena
    img = np.empty((h, w, 3), np.float32)
    img[:] = (45, 50, 48)
    c = (round(cx * ONE), round(cy * ONE))
    cv2.circle(img, c, round(1.04 * r * ONE), (90, 94, 98), -1, cv2.LINE_AA, SHIFT)
    cv2.circle(img, c, round(r * ONE), floor_bgr, -1, cv2.LINE_AA, SHIFT)
    for color, x, y, side, ang in boxes:
        pts = square(x, y, side, ang)
        cv2.fillConvexPoly(img, pts, BGR[color], cv2.LINE_AA, SHIFT)
        if outline_px:
            dark = tuple(0.35 * v for v in BGR[color])
            cv2.polylines(img, [pts], True, dark, outline_px, cv2.LINE_AA, SHIFT)
    if person is not None:
        px, py, pw = person
        if arms_to is not None:
            for dy in (-0.3 * pw, 0.3 * pw):
                cv2.line(
                    img,
                    (round(px), round(py + dy)),
                    (round(arms_to[0]), round(arms_to[1] + 0.4 * dy)),
                    skin_bgr,
                    max(1, round(0.11 * pw)),
                    cv2.LINE_AA,
                )
        cv2.ellipse(img, (round(px), round(py)), (round(0.39 * pw), round(0.5 * pw)), 0, 0, 360, (110, 118, 125), -1)
        cv2.ellipse(
            img, (round(px + 0.06 * pw), round(py)), (round(0.23 * pw), round(0.19 * pw)), 0, 0, 360, (25, 30, 38), -1
        )
    ramp = np.linspace(-1.0, 1.0, w, dtype=np.float32)[None, :, None]
    img *= 1.0 + gradient * ramp
    img += np.random.default_rng(seed).normal(0.0, noise_std, img.shape).astype(np.float32)
    out = np.clip(img, 0, 255).astype(np.uint8)
    if jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        assert ok
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


def match(dets, boxes, side: float) -> list[int]:
    """Index of the detection matched to each box (same colour, nearest, each used once); -1 if none."""
    used: set[int] = set()
    out = []
    for color, x, y, *_ in boxes:
        cands = [
            (math.hypot(d.xy_px[0] - x, d.xy_px[1] - y), j)
            for j, d in enumerate(dets)
            if d.color == color and j not in used
        ]
        best = min(cands, default=(np.inf, -1))
        if best[0] < 0.15 * side:
            used.add(best[1])
            out.append(best[1])
        else:
            out.append(-1)
    return out


def assert_all_found_once(dets, boxes, side: float) -> None:
    idx = match(dets, boxes, side)
    errs = [
        (b[0], round(min((math.hypot(d.xy_px[0] - b[1], d.xy_px[1] - b[2]) / side for d in dets), default=-1), 3))
        for b in boxes
    ]
    assert -1 not in idx, f"a box was missed or misplaced; nearest error / side per box: {errs}"
    assert len(dets) == len(boxes), f"{len(dets)} detections for {len(boxes)} boxes"


def spread_boxes(arena: tuple[float, float, float], side: float, n_per_color: int, seed: int) -> list:
    """Non-touching boxes of every colour on a jittered ring pattern inside the floor."""
    cx, cy, r = arena
    rng = np.random.default_rng(seed)
    n = 3 * n_per_color
    out = []
    for i in range(n):
        rad = (0.35 if i % 2 else 0.7) * r
        a = 2 * math.pi * i / n + rng.uniform(-0.1, 0.1)
        out.append(
            ("red green blue".split()[i % 3], cx + rad * math.cos(a), cy + rad * math.sin(a), side, rng.uniform(0, 90))
        )
    return out


def detector(arena, **kw) -> BoxDetector:
    return BoxDetector(DetectionParams(), arena_from_override(*arena, radius_m=1.5), **kw)


@pytest.mark.parametrize("size", [(320, 240), (640, 480), (1920, 1080)])
@pytest.mark.parametrize("side_d", [0.05, 0.09])
def test_every_box_found_once_with_its_colour(size, side_d):
    w, h = size
    arena = (0.52 * w, 0.5 * h, 0.42 * h)
    side = side_d * 2 * arena[2]
    boxes = spread_boxes(arena, side, 3, seed=w)
    det = detector(arena)
    dets = det.detect(draw(size, arena, boxes), frame=7, t_ns=123)
    assert_all_found_once(dets, boxes, side)
    assert all(d.frame == 7 and d.t_ns == 123 for d in dets)
    # The learned single-box area is the boxes' (outline and blur included).
    # The dark outline is drawn centred on the edge, so a box's blob may include up to a pixel more.
    assert side * side * 0.8 < det.single_box_area_px_ < (side + 1.5) ** 2 * 1.2


def test_world_coordinates_follow_the_calibration():
    size, arena = (640, 480), (320.0, 240.0, 200.0)
    side = 0.07 * 400
    boxes = [("red", 420.0, 240.0, side, 0.0), ("blue", 320.0, 140.0, side, 0.0), ("green", 250.0, 300.0, side, 0.0)]
    cal = ArenaCalibration(*arena, radius_m=2.0)
    dets = BoxDetector(DetectionParams(), cal).detect(draw(size, arena, boxes), frame=0, t_ns=0)
    assert_all_found_once(dets, boxes, side)
    for d in dets:
        expect = cal.px_to_world(np.array(d.xy_px))[0]
        assert d.xy_m == pytest.approx(tuple(expect))
    red = next(d for d in dets if d.color == "red")
    assert red.xy_m == pytest.approx((1.0, 0.0), abs=0.15 * side * cal.m_per_px)


LAYOUTS = {
    "row2": [(0, 0), (1, 0)],
    "row3": [(0, 0), (1, 0), (2, 0)],
    "row4": [(0, 0), (1, 0), (2, 0), (3, 0)],
    "block2x2": [(0, 0), (1, 0), (0, 1), (1, 1)],
    "L3": [(0, 0), (1, 0), (0, 1)],
}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("angle_deg", [0.0, 35.0])
@pytest.mark.parametrize("learned", [True, False], ids=["learned-area", "given-side"])
def test_touching_boxes_split_into_one_detection_each(layout, angle_deg, learned):
    size = (640, 480)
    arena = (320.0, 240.0, 200.0)
    side = 0.07 * 400
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    cells = np.array(LAYOUTS[layout], dtype=float)
    cells -= cells.mean(axis=0)
    centres = (cells * side) @ rot.T + [arena[0] - 40, arena[1] + 10]
    group = [("green", x, y, side, angle_deg) for x, y in centres]
    singles = [("red", 420.0, 140.0, side, 10.0), ("blue", 430.0, 330.0, side, 50.0), ("red", 200.0, 380.0, side, 70)]
    boxes = group + (singles if learned else [])
    kw = {} if learned else {"box_side_m": side * 1.5 / arena[2]}
    dets = detector(arena, **kw).detect(draw(size, arena, boxes, seed=len(group)), frame=0, t_ns=0)
    assert_all_found_once(dets, boxes, side)


def test_person_alone_is_not_a_box():
    size, arena = (640, 480), (320.0, 240.0, 200.0)
    for skin in [(120, 160, 210), (70, 100, 150), hsv_bgr(15, 0.35, 0.8), (100, 110, 120)]:
        img = draw(size, arena, [], person=(300.0, 250.0, 0.34 * 200), arms_to=(360.0, 250.0), skin_bgr=skin)
        assert detector(arena).detect(img, frame=0, t_ns=0) == [], f"skin {skin}"


def test_pushed_box_touched_by_arms_is_one_detection():
    size, arena = (640, 480), (320.0, 240.0, 200.0)
    side = 0.07 * 400
    boxes = spread_boxes(arena, side, 2, seed=3)
    # The person stands behind the first box, hands on its near face.
    _, bx, by, _, _ = boxes[0]
    dx, dy = (bx - arena[0]), (by - arena[1])
    n = math.hypot(dx, dy)
    person = (bx - 1.3 * side * dx / n, by - 1.3 * side * dy / n, 0.34 * 200)
    img = draw(size, arena, boxes, person=person, arms_to=(bx - 0.45 * side * dx / n, by - 0.45 * side * dy / n))
    dets = detector(arena).detect(img, frame=0, t_ns=0)
    idx = match(dets, boxes[:1], side)
    assert idx != [-1]
    assert sum(d.color == boxes[0][0] for d in dets) == sum(b[0] == boxes[0][0] for b in boxes)


def test_fully_hidden_box_gives_none_and_half_hidden_box_is_found():
    size, arena = (640, 480), (320.0, 240.0, 200.0)
    side = 0.07 * 400
    pw = 0.34 * 200  # shirt ellipse semi-axes 0.39 pw x 0.5 pw = 26.5 x 34 px
    px, py = 300.0, 240.0
    hidden = ("blue", px, py, side * 0.6, 0.0)
    # Straddles the ellipse's right edge: about half of it shows.
    half = ("red", px + 0.39 * pw, py, side, 0.0)
    others = [("green", 420.0, 150.0, side, 0.0), ("blue", 430.0, 330.0, side, 30.0), ("red", 200.0, 380.0, side, 60)]
    img = draw(size, arena, [hidden, half, *others], person=(px, py, pw))
    det = detector(arena, box_side_m=side * 1.5 / arena[2])
    dets = det.detect(img, frame=0, t_ns=0)
    assert not any(d.color == "blue" and math.hypot(d.xy_px[0] - px, d.xy_px[1] - py) < side for d in dets)
    reds = [d for d in dets if d.color == "red" and math.hypot(d.xy_px[0] - half[1], d.xy_px[1] - half[2]) < side]
    assert len(reds) == 1
    assert match(dets, others, side).count(-1) == 0


def test_boxes_outside_the_floor_and_small_specks_are_ignored():
    size, arena = (640, 480), (320.0, 240.0, 180.0)
    side = 0.07 * 360
    inside = [("red", 320.0, 240.0, side, 0.0), ("green", 380.0, 200.0, side, 20.0), ("blue", 260.0, 300.0, side, 0)]
    outside = [("red", 40.0, 40.0, side, 0.0), ("blue", 600.0, 440.0, side, 0.0)]
    specks = [("green", 250.0, 180.0, 0.2 * side, 0.0), ("red", 400.0, 300.0, 0.25 * side, 0.0)]
    dets = detector(arena).detect(draw(size, arena, inside + outside + specks), frame=0, t_ns=0)
    assert_all_found_once(dets, inside, side)


def test_strong_light_gradient_and_noise_without_jpeg_or_outline():
    size, arena = (320, 240), (150.0, 125.0, 0.45 * 240)
    side = 0.06 * 2 * arena[2]
    boxes = spread_boxes(arena, side, 4, seed=9)
    img = draw(size, arena, boxes, gradient=0.25, noise_std=8.0, outline_px=0, jpeg_quality=None, seed=9)
    assert_all_found_once(detector(arena).detect(img, frame=0, t_ns=0), boxes, side)


@pytest.mark.parametrize("angle_deg", [0.0, 30.0])
def test_a_box_larger_than_the_single_box_area_is_one_detection_when_it_fills_a_square(angle_deg):
    """A box of 1.7 single-box areas (the area learned on boxes the colour gates shaved) would be split
    in two by its area; two or three touching boxes never fill a square, so it stays one. Two such
    boxes side by side are still two."""
    size, arena = (640, 480), (320.0, 240.0, 200.0)
    side = 0.07 * 400
    big = 1.3 * side
    det = detector(arena, box_side_m=side * 1.5 / arena[2])
    one = [("red", 300.0, 220.0, big, angle_deg)]
    dets = det.detect(draw(size, arena, one), frame=0, t_ns=0)
    assert len(dets) == 1 and math.hypot(dets[0].xy_px[0] - 300.0, dets[0].xy_px[1] - 220.0) < 0.1 * side
    pair = [("red", 300.0, 220.0, side, 0.0), ("red", 300.0 + side, 220.0, side, 0.0)]
    assert_all_found_once(det.detect(draw(size, arena, pair), frame=1, t_ns=1), pair, side)


def test_added_colour_class_is_detected():
    size, arena = (640, 480), (320.0, 240.0, 200.0)
    side = 0.07 * 400
    BGR_YELLOW = hsv_bgr(58, 0.85, 0.85)
    img = draw(size, arena, spread_boxes(arena, side, 2, seed=1))
    cv2.fillConvexPoly(img, np.round(cv2.boxPoints(((330, 250), (side, side), 15))).astype(np.int32), BGR_YELLOW)
    params = DetectionParams(colors=(*default_colors(), ColorClass("yellow", ((45.0, 70.0),), 0.5, 0.3)))
    dets = BoxDetector(params, arena_from_override(*arena, radius_m=1.5)).detect(img, frame=0, t_ns=0)
    yellow = [d for d in dets if d.color == "yellow"]
    assert len(yellow) == 1 and math.hypot(yellow[0].xy_px[0] - 330, yellow[0].xy_px[1] - 250) < 0.15 * side


def test_red_hue_range_wraps_through_zero():
    (lo1, hi1), (lo2, hi2) = [(lo[0], hi[0]) for lo, hi in default_colors()[0].cv_bounds()]
    assert (lo1, hi2) != (0, 179) and hi1 == 179 and lo2 == 0


def test_parameter_validation_names_the_key():
    with pytest.raises(ConfigError, match="min_visible_area"):
        DetectionParams(min_visible_area=0.0)
    with pytest.raises(ConfigError, match="box_side_max_d"):
        DetectionParams(box_side_min_d=0.1, box_side_max_d=0.05)
    with pytest.raises(ConfigError, match="hue_ranges_deg"):
        ColorClass("pink", ((300.0, 400.0),))
    with pytest.raises(ConfigError, match="duplicate"):
        DetectionParams(colors=(default_colors()[0], default_colors()[0]))
    with pytest.raises(ConfigError, match="box_side_m"):
        BoxDetector(DetectionParams(), arena_from_override(10, 10, 5, radius_m=1.0), box_side_m=0.0)


# --- rendered frames ------------------------------------------------------------------------


def _truth_with_groups(n_frames: int = 3):
    from recordings.truth import BoxSpec, GoalSegment, SceneTruth

    side = 0.2
    xy = [
        (0.8, 0.0),
        (-0.6, 0.5),
        (0.0, -0.9),  # singles: red, green, blue
        (-0.5, -0.3),
        (-0.5 + side, -0.3),  # touching blue pair
        (0.3, 0.6),
        (0.3 + side, 0.6),
        (0.3, 0.6 + side),  # touching red L
        (0.95, -0.7),
        (-1.0, -0.55),
    ]  # near the wall
    colors = ["red", "green", "blue", "blue", "blue", "red", "red", "red", "green", "green"]
    n = len(xy)
    t = n_frames
    return SceneTruth(
        seed=0,
        rate_hz=10.0,
        arena_radius_m=1.5,
        wall_thickness_m=0.06,
        boxes=[BoxSpec(i, c, side) for i, c in enumerate(colors)],
        t_s=np.arange(t) / 10.0,
        box_xy_m=np.repeat(np.array(xy, float)[None], t, axis=0),
        box_angle_rad=np.zeros((t, n)),
        # The person stands in the middle, clear of every box; arms reach for box 0 while pushing.
        person_xy_m=np.tile([0.2, -0.1], (t, 1)),
        person_heading_rad=np.zeros(t),
        person_target_box=np.zeros(t, int),
        pushing=np.ones(t, bool),
        goal_index=np.zeros(t, int),
        goal_segments=[GoalSegment("to-line", 0.0, 0.2, 0.0)],
        pushes=[],
    )


@pytest.mark.parametrize(
    "size, kw",
    [
        ((320, 240), {}),
        ((1280, 720), {"jpeg_quality": 50, "light_gradient": 0.25}),
        ((1920, 1080), {"arena_radius_frac_h": 0.32, "arena_center_offset_frac": (0.3, 0.1), "noise_std": 6.0}),
    ],
)
@pytest.mark.parametrize("arms", ["skin", "sleeve"])
def test_rendered_frames_every_box_once(size, kw, arms):
    render = pytest.importorskip("recordings.render")
    truth = _truth_with_groups()
    ren = render.SceneRenderer(truth, size=size, params=render.RenderParams(arms=arms, **kw), seed=5)
    side = 0.2 / ren.calibration.m_per_px
    boxes = [(b.color, *ren.calibration.world_to_px(truth.box_xy_m[0, i])[0]) for i, b in enumerate(truth.boxes)]
    det = BoxDetector(DetectionParams(), ren.calibration)
    for k in range(truth.n_frames):
        assert_all_found_once(det.detect(ren.render(k), frame=k, t_ns=k), boxes, side)
    # The dark outline is drawn centred on the edge, so a box's blob may include up to a pixel more.
    assert side * side * 0.8 < det.single_box_area_px_ < (side + 1.5) ** 2 * 1.2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_class_lookup_tables_equal_the_union_of_inrange_boxes(seed):
    from tracking.detection import _class_luts

    rng = np.random.default_rng(seed)
    colors = (*default_colors(), ColorClass("teal", ((160.0, 200.0), (300.0, 320.0)), 0.6, 0.5))
    hsv = np.column_stack(
        (rng.integers(0, 180, 20000), rng.integers(0, 256, 20000), rng.integers(0, 256, 20000))
    ).astype(np.uint8).reshape(100, 200, 3)
    lut_h, lut_s, lut_v = _class_luts(colors)
    label = lut_h[hsv[..., 0]] & lut_s[hsv[..., 1]] & lut_v[hsv[..., 2]]
    for bit, c in enumerate(colors):
        want = np.zeros(hsv.shape[:2], bool)
        for lo, hi in c.cv_bounds():
            want |= cv2.inRange(hsv, lo, hi) > 0
        np.testing.assert_array_equal((label & (1 << bit)) > 0, want)


def test_more_than_eight_colour_classes_is_a_config_error():
    colors = tuple(ColorClass(f"c{i}", ((10.0 * i, 10.0 * i + 5.0),)) for i in range(9))
    with pytest.raises(ConfigError, match="detection.colors"):
        DetectionParams(colors=colors)


@pytest.mark.parametrize("downscale", ["sample", "area"])
@pytest.mark.parametrize("size", [(1280, 720), (1920, 1080)])
def test_both_downscale_methods_find_every_box_without_offset(size, downscale):
    """Frames large enough to be reduced 2x or 4x, with harsh noise and compression: each method
    finds every box once, and the work-to-image mapping leaves no bias beyond a quarter of a
    work pixel (dropping the block offset would shift every centroid by half a block)."""
    w, h = size
    arena = (0.52 * w, 0.5 * h, 0.42 * h)
    side = 0.07 * 2 * arena[2]
    boxes = spread_boxes(arena, side, 3, seed=5)
    det = BoxDetector(DetectionParams(downscale=downscale), arena_from_override(*arena, radius_m=1.5))
    dets = det.detect(draw(size, arena, boxes, noise_std=8.0, jpeg_quality=40), frame=0, t_ns=0)
    assert_all_found_once(dets, boxes, side)
    block = 1.0 / det.work_scale[0]
    assert block >= 2
    err = np.array([[dets[j].xy_px[0] - b[1], dets[j].xy_px[1] - b[2]] for b, j in zip(boxes, match(dets, boxes, side),
                                                                                     strict=True)])
    assert np.abs(err).max() < 0.05 * side
    assert np.abs(err.mean(axis=0)).max() < 0.25 * block


def test_unknown_downscale_method_is_a_config_error():
    with pytest.raises(ConfigError, match="downscale"):
        DetectionParams(downscale="bicubic")


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("side", [9.0, 24.0, 40.0])
def test_kmeans_puts_one_centre_on_each_rasterised_square(layout, side):
    """Large blobs are clustered on a subsample first: the centres still land on the squares and
    the member counts split the pixels evenly, and the same blob always gives the same answer."""
    from scipy.optimize import linear_sum_assignment

    from tracking.detection import _kmeans

    a = math.radians(20.0)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    centres = (np.array(LAYOUTS[layout], dtype=float) * side) @ rot.T + 3 * side
    canvas = np.zeros((int(8 * side), int(8 * side)), np.uint8)
    for x, y in centres:
        cv2.fillConvexPoly(canvas, square(x, y, side, 20.0), 1, cv2.LINE_8, SHIFT)
    ys, xs = np.nonzero(canvas)
    pts = np.column_stack((xs, ys)).astype(float)
    got, counts = _kmeans(pts, len(centres), iters=20)
    cost = np.linalg.norm(got[:, None, :] - centres[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    assert cost[rows, cols].max() < 0.1 * side
    assert counts.sum() == len(pts) and counts.min() > 0.8 * len(pts) / len(centres)
    again, _ = _kmeans(pts, len(centres), iters=20)
    np.testing.assert_array_equal(got, again)


# --- blobs found on a coarser scale ----------------------------------------------------------


@pytest.mark.parametrize(
    "min_side_px, blocks",
    # (smallest expected box side in image pixels, (work block, find block)) with the default
    # 10 px work and 6 px find sides: small boxes are not reduced at all.
    [(7.0, (1, 1)), (13.0, (1, 2)), (21.0, (2, 2)), (25.0, (2, 4)), (50.0, (4, 8))],
)
def test_reductions_follow_the_expected_box_side(min_side_px, blocks):
    r = min_side_px / (2 * DetectionParams().box_side_min_d)
    size = (int(2.6 * r) + 8, int(2.2 * r) + 8)
    det = BoxDetector(DetectionParams(), arena_from_override(size[0] / 2, size[1] / 2, r, radius_m=1.5))
    det.detect(np.zeros((size[1], size[0], 3), np.uint8), frame=0, t_ns=0)
    assert (round(1 / det.work_scale[0]), round(1 / det.find_scale)) == blocks


@pytest.mark.parametrize("downscale", ["sample", "area"])
def test_blobs_found_coarser_are_measured_like_on_the_work_scale(downscale):
    """A frame whose boxes are found 4x reduced and measured 2x reduced gives the same boxes,
    areas and (within a tenth of a work pixel, noise apart) positions as finding them 2x reduced."""
    size, arena = (1280, 720), (660.0, 360.0, 300.0)
    side = 0.07 * 600
    boxes = spread_boxes(arena, side, 3, seed=2)
    boxes += [("red", 660.0 + dx, 360.0, side, 0.0) for dx in (-0.5 * side, 0.5 * side)]  # a touching pair
    frame = draw(size, arena, boxes, noise_std=8.0, jpeg_quality=40)
    two = BoxDetector(DetectionParams(downscale=downscale), arena_from_override(*arena, radius_m=1.5))
    one = BoxDetector(
        DetectionParams(downscale=downscale, find_box_side_px=10.0), arena_from_override(*arena, radius_m=1.5)
    )
    got_two, got_one = (d.detect(frame, frame=0, t_ns=0) for d in (two, one))
    assert (1 / two.find_scale, 1 / two.work_scale[0]) == (4, 2) and 1 / one.find_scale == 2
    for dets in (got_two, got_one):
        assert_all_found_once(dets, boxes, side)
    for a, b in zip(match(got_two, boxes, side), match(got_one, boxes, side), strict=True):
        da, db = got_two[a], got_one[b]
        assert math.dist(da.xy_px, db.xy_px) < 0.2 * 2
        assert da.area_px == pytest.approx(db.area_px, rel=0.1)


def test_boxes_a_few_pixels_apart_keep_their_own_pixels():
    """Same-colour boxes separated by gaps narrower than the ring a coarse blob claims around
    itself (a wide opening widens the ring) are placed where each is placed alone: neither
    claims the other's pixels."""
    size, arena = (1280, 720), (640.0, 360.0, 300.0)
    side = 0.07 * 600
    left, right = [], []
    for k, (gap, dx) in enumerate([(g, dx) for g in (10.0, 12.0, 14.0) for dx in (0.0, 1.5)]):
        y = 150.0 + 80.0 * k
        left.append(("blue", 560.0 + dx, y, side, 0.0))
        right.append(("blue", 560.0 + dx + side + gap, y, side, 0.0))

    def found(boxes):
        det = BoxDetector(DetectionParams(open_side=0.5), arena_from_override(*arena, radius_m=1.5))
        dets = det.detect(draw(size, arena, boxes, noise_std=2.0, jpeg_quality=None), frame=0, t_ns=0)
        assert 1 / det.find_scale > 1 / det.work_scale[0]
        assert_all_found_once(dets, boxes, side)
        return [dets[j].xy_px for j in match(dets, boxes, side)]

    together = found(left + right)
    alone = found(left) + found(right)
    assert np.abs(np.subtract(together, alone)).max() < 0.1


def test_find_side_above_the_work_side_is_a_config_error():
    with pytest.raises(ConfigError, match="find_box_side_px"):
        DetectionParams(work_box_side_px=8.0, find_box_side_px=9.0)


def test_the_learning_window_is_the_side_prior_widened_for_blur():
    arena = ArenaCalibration(cx_px=320.0, cy_px=240.0, r_px=200.0, radius_m=1.5)
    detector = BoxDetector(DetectionParams(), arena)  # prior: 5-9 % of a 400 px diameter, 20-36 px
    assert detector.learns_side_px(20.0) and detector.learns_side_px(36.0)
    assert detector.learns_side_px(16.0) and not detector.learns_side_px(15.0)  # area 0.6 of 20 px squared
    assert detector.learns_side_px(38.0) and not detector.learns_side_px(39.0)  # area 1.15 of 36 px squared
    sized = BoxDetector(DetectionParams(), arena, box_side_m=0.45)  # 60 px
    assert sized.learns_side_px(60.0) and not detector.learns_side_px(60.0)


# --- a merged group partly hidden -------------------------------------------------------------


def _row_split_when_the_end_box_is_partly_hidden(params: DetectionParams, cover_side: float):
    """A touching row of four blue boxes (no outline, one merged blob) seen whole, then with the
    person's shirt over `cover_side` of the first box's side, the next frame -> (shifts (4,) px of
    the split centres along the row since the whole view, areas (4,) px), first box first."""
    size, arena, side = (640, 480), (320.0, 240.0, 200.0), 26.0
    row = [("blue", 300.0, 230.0 + k * side, side, 0.0) for k in range(4)]
    det = BoxDetector(params, arena_from_override(*arena, radius_m=1.5))
    whole = sorted(det.detect(draw(size, arena, row, outline_px=0, seed=1), frame=0, t_ns=0),
                   key=lambda d: d.xy_px[1])
    # The shirt reaches 0.8 side below its centre; the first box's top edge is half a side above its own.
    shirt_y = 230.0 - (1.3 - cover_side) * side
    covered = draw(size, arena, row, outline_px=0, seed=2, person=(300.0, shirt_y, 1.6 * side))
    dets = sorted(det.detect(covered, frame=1, t_ns=100_000_000), key=lambda d: d.xy_px[1])
    assert len(whole) == len(dets) == 4
    shifts = np.array([b.xy_px[1] - a.xy_px[1] for a, b in zip(whole, dets, strict=True)])
    return shifts, np.array([d.area_px for d in dets])


@pytest.mark.parametrize("cover_side", [0.25, 0.45])
def test_partly_hidden_box_in_a_merged_row_leaves_the_other_centres_in_place(cover_side):
    """Split from the previous frame's centres, the boxes away from the covered one stay put and
    the covered one shows as a partial view (its area short); split cold, the deficit is spread
    over the row: every centre moves away from the hidden part and no box looks partial."""
    warm, warm_area = _row_split_when_the_end_box_is_partly_hidden(DetectionParams(), cover_side)
    # Cold: neither the previous frame's centres nor the last whole split's.
    cold, cold_area = _row_split_when_the_end_box_is_partly_hidden(
        DetectionParams(warm_split_sse_tol=-1.0, whole_split_sse_tol=-1.0), cover_side
    )
    side = 26.0
    assert np.abs(warm[2:]).max() < 0.05 * side
    assert warm_area[0] < 0.9 * np.median(warm_area[1:])
    assert cold[1] > 0.1 * side and cold[1] > 2.0 * warm[1]


def test_warm_split_is_not_used_across_a_frame_gap():
    """The previous split seeds only the next frame's: fed a later frame, the detector splits cold.
    (The split of a covered blob from its last whole one, which outlasts a frame gap, is off here.)"""
    size, arena, side = (640, 480), (320.0, 240.0, 200.0), 26.0
    row = [("blue", 300.0, 230.0 + k * side, side, 0.0) for k in range(4)]
    whole = draw(size, arena, row, outline_px=0, seed=1)
    covered = draw(size, arena, row, outline_px=0, seed=2, person=(300.0, 230.0 - 0.9 * side, 1.6 * side))

    def split(params: DetectionParams, frame: int) -> list:
        det = BoxDetector(params, arena_from_override(*arena, radius_m=1.5))
        det.detect(whole, frame=0, t_ns=0)
        return sorted(d.xy_px for d in det.detect(covered, frame=frame, t_ns=frame * 100_000_000))

    cold = split(DetectionParams(warm_split_sse_tol=-1.0, whole_split_sse_tol=-1.0), 1)
    warm = DetectionParams(whole_split_sse_tol=-1.0)
    assert split(warm, 1) != cold
    assert split(warm, 5) == cold


def test_a_stale_warm_start_loses_to_the_cold_split():
    """Warm centres all along the top row of a 2x2 block (the blob changed since the last frame)
    converge to four vertical strips, a local minimum whose sum of squares is about twice the
    cold split's: the cold split is returned, and only a tolerance that accepts anything keeps
    the stale one."""
    from scipy.optimize import linear_sum_assignment

    from tracking.detection import _kmeans

    side = 20.0
    centres = np.array([[30.0 + dx * side, 30.0 + dy * side] for dy in (0, 1) for dx in (0, 1)])
    canvas = np.zeros((80, 80), np.uint8)
    for x, y in centres:
        cv2.fillConvexPoly(canvas, square(x, y, side, 0.0), 1, cv2.LINE_8, SHIFT)
    ys, xs = np.nonzero(canvas)
    pts = np.column_stack((xs, ys)).astype(float)
    stale = np.array([[25.0, 30.0], [35.0, 30.0], [45.0, 30.0], [55.0, 30.0]])

    def worst_error(got):
        cost = np.linalg.norm(got[:, None, :] - centres[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(cost)
        return cost[rows, cols].max()

    cold, _ = _kmeans(pts, 4, iters=20)
    guarded, _ = _kmeans(pts, 4, iters=20, warm=stale, warm_tol=0.15)
    np.testing.assert_array_equal(guarded, cold)
    assert worst_error(cold) < 0.1 * side
    anything, _ = _kmeans(pts, 4, iters=20, warm=stale, warm_tol=10.0)
    assert worst_error(anything) > 0.25 * side


def _raster(shapes: list[np.ndarray], size: int) -> np.ndarray:
    """(P,2) float pixel coordinates of the filled fixed-point polygons."""
    canvas = np.zeros((size, size), np.uint8)
    for poly in shapes:
        cv2.fillConvexPoly(canvas, poly, 1, cv2.LINE_8, SHIFT)
    ys, xs = np.nonzero(canvas)
    return np.column_stack((xs, ys)).astype(float)


def _disc(x: float, y: float, r: float) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * math.pi, 64, endpoint=False)
    return np.round(np.column_stack((x + r * np.cos(t), y + r * np.sin(t))) * ONE).astype(np.int32)


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("r", [1.5, 3.0, 7.0, 15.0])
def test_the_split_bound_holds_for_rasterised_discs_the_most_compact_clusters(k, r):
    """k separate rasterised discs split into their discs: no split of a pixel set has a smaller sum
    of squares than its discs' (the bound's extremal case), and the bound stays close below it."""
    from tracking.detection import _min_split_sse, _sse

    gap = 2 * r + 4
    pts = _raster([_disc(5 + r + i * gap, 5 + r, r) for i in range(k)], int(k * gap + 2 * r + 10))
    centres = np.array([pts[np.abs(pts[:, 0] - (5 + r + i * gap)) <= r + 1].mean(axis=0) for i in range(k)])
    sse = _sse(pts, centres)
    bound = _min_split_sse(len(pts), k)
    assert bound <= sse
    if r >= 7.0:
        assert sse < 1.1 * bound


@given(
    mask=hnp.arrays(np.uint8, (12, 12), elements=st.integers(0, 1)),
    seeds=hnp.arrays(np.float64, (4, 2), elements=st.floats(0.0, 11.0)),
    k=st.integers(1, 4),
)
@settings(max_examples=200, deadline=None)
def test_no_split_of_any_pixel_set_beats_the_bound(mask, seeds, k):
    """Any pixels, any k centres: the nearest-centre sum of squares is at least the bound."""
    from tracking.detection import _min_split_sse, _sse

    ys, xs = np.nonzero(mask)
    pts = np.column_stack((xs, ys)).astype(float)
    if len(pts) < k:
        return
    assert _sse(pts, seeds[:k]) >= _min_split_sse(len(pts), k)


@given(
    mask=hnp.arrays(np.uint8, (9, 11), elements=st.integers(0, 1)),
    centres=hnp.arrays(np.float64, (6, 2), elements=st.floats(-4.0, 16.0)),
    reach=st.floats(0.0, 6.0),
    origin=st.tuples(st.integers(-5, 5), st.integers(-5, 5)),
)
@settings(max_examples=300, deadline=None)
def test_distances_to_a_blob_from_its_edge_pixels_equal_those_to_every_pixel(mask, centres, reach, origin):
    """The nearest pixel of a blob is an edge pixel or the grid point nearest to the query: the
    distances from the edge and the mask are those over every pixel, to the last bit."""
    from tracking.detection import _min_d2, _PixelSet

    pix = _PixelSet.of_mask(mask, origin)
    c = centres + np.array(origin, dtype=float)
    np.testing.assert_array_equal(pix.min_d2(c, reach), _min_d2(pix.pts, c, reach))
    assert len(pix.edge) <= len(pix.pts)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("shift", [(0.0, 0.0), (1.3, -0.7), (4.0, 3.0)])
def test_a_warm_split_taken_without_the_seeded_runs_is_the_one_they_would_keep(monkeypatch, layout, shift):
    """The seeded runs are skipped only when they could not reject the warm split: with the early
    acceptance switched off (a bound of zero) every result is the same, and for whole squares
    with warm centres near theirs the seeded runs are indeed skipped."""
    import tracking.detection as detection

    side = 14.0
    truth = np.array(LAYOUTS[layout], dtype=float) * side + 2 * side
    pts = _raster([square(x, y, side, 25.0) for x, y in truth], int(8 * side))
    warm = truth + np.array(shift)
    seeded = []
    farthest = detection._farthest_seeds

    def counting(*args):
        seeded.append(1)
        return farthest(*args)

    monkeypatch.setattr(detection, "_farthest_seeds", counting)
    early = detection._kmeans(pts, len(truth), iters=20, warm=warm, warm_tol=0.15)
    skipped = not seeded
    monkeypatch.setattr(detection, "_min_split_sse", lambda n, k: 0.0)
    full = detection._kmeans(pts, len(truth), iters=20, warm=warm, warm_tol=0.15)
    np.testing.assert_array_equal(early[0], full[0])
    np.testing.assert_array_equal(early[1], full[1])
    if shift != (4.0, 3.0):
        assert skipped


def test_a_blob_is_split_into_no_more_boxes_than_its_colour_has_left():
    """A row of five blue boxes that measures more than five single-box areas (here drawn 6 % larger
    than the lone boxes the area is learned from: 5.6 areas) is split into six without the counts;
    with the tracker's counts (six blues, one of them alone elsewhere) into five, one per box."""
    size, arena, side = (320, 240), (160.0, 120.0, 100.0), 9.0
    alone = [("red", 110.0 + 30 * k, 80.0, side, 0.0) for k in range(3)] + [("blue", 110.0, 60.0, side, 0.0)]
    big = 1.06 * side
    row = [("blue", 120.0 + k * big, 140.0, big, 0.0) for k in range(5)]
    frame = draw(size, arena, alone + row, outline_px=0, seed=1, noise_std=2.0, gradient=0.0)

    def row_pieces(counts, **kw) -> list:
        det = BoxDetector(DetectionParams(**kw), arena_from_override(*arena, radius_m=1.5))
        det.box_counts = counts
        dets = [det.detect(frame, frame=k, t_ns=k) for k in range(3)][-1]
        return [d for d in dets if d.color == "blue" and d.xy_px[1] > 100.0]

    assert len(row_pieces(None)) == 6
    capped = row_pieces({"red": 3, "blue": 6})
    assert len(capped) == 5 and -1 not in match(capped, row, 0.7 * big)
    assert len(row_pieces({"red": 3, "blue": 6}, cap_split_at_counts=False)) == 6
    # A count learned one short leaves the row a box's worth over it: not capped, so the box the
    # count missed still shows and can become a track.
    assert len(row_pieces({"red": 3, "blue": 5})) == 6


def test_the_cap_holds_after_another_colour_s_blob_was_split_in_the_same_frame():
    """Two touching red boxes, found before the blue row and split by k-means, leave the blue row's
    cap in force: five pieces, one per box, as without the red pair."""
    size, arena, side = (320, 240), (160.0, 120.0, 100.0), 9.0
    reds = [("red", 110.0, 80.0, side, 0.0), ("red", 110.0 + side, 80.0, side, 0.0), ("red", 170.0, 80.0, side, 0.0)]
    alone = [*reds, ("blue", 110.0, 60.0, side, 0.0)]
    big = 1.06 * side
    row = [("blue", 120.0 + k * big, 140.0, big, 0.0) for k in range(5)]
    frame = draw(size, arena, alone + row, outline_px=0, seed=1, noise_std=2.0, gradient=0.0)
    det = BoxDetector(DetectionParams(), arena_from_override(*arena, radius_m=1.5))
    det.box_counts = {"red": 3, "blue": 6}
    dets = [det.detect(frame, frame=k, t_ns=k) for k in range(3)][-1]
    assert len([d for d in dets if d.color == "red"]) == 3  # the pair was split
    pieces = [d for d in dets if d.color == "blue" and d.xy_px[1] > 100.0]
    assert len(pieces) == 5 and -1 not in match(pieces, row, 0.7 * big)


_ROW_SIDE = 28.0


def red_row_under_the_shirt(covers: list[float], *, first_seed: int) -> list[np.ndarray]:
    """A row of three touching reds (and three lone greens, at three angles, to learn the single-box
    area from): three whole frames, then one per `covers` entry with the person's shirt over that
    fraction of the right red."""
    size, arena, side, by = (640, 480), (320.0, 240.0, 200.0), _ROW_SIDE, 240.0
    xs = [280.0 + k * side for k in range(3)]
    boxes = [("red", x, by, side, 0.0) for x in xs]
    boxes += [("green", 250.0 + 60 * k, 130.0, side, 10.0 * k) for k in range(3)]
    pw = 0.34 * 200
    frames = [draw(size, arena, boxes, seed=k) for k in range(3)]
    # The shirt's left edge hides `c` of the right box.
    frames += [draw(size, arena, boxes, person=(xs[2] + 0.39 * pw + (0.5 - c) * side, by, pw), seed=first_seed + j)
               for j, c in enumerate(covers)]
    return frames


def red_xs(frames: list[np.ndarray], **kw) -> list[list[float]]:
    """Each frame's red detections' x (image px), sorted, from one detector over the frames in order."""
    det = BoxDetector(DetectionParams(**kw), arena_from_override(320.0, 240.0, 200.0, radius_m=1.5))
    return [sorted(d.xy_px[0] for d in det.detect(f, frame=k, t_ns=k) if d.color == "red")
            for k, f in enumerate(frames)]


@pytest.mark.parametrize("cover", [0.25, 0.35])
def test_a_box_of_a_merged_row_partly_hidden_leaves_its_neighbours_centres_in_place(cover):
    """A row of three touching reds, then the person's shirt over `cover` of the right one for five
    frames: the other two keep the centres of the whole split, the hidden one moves to the centroid
    of what shows (cover / 2 sides inward). Plain k-means shifts the boundary into the middle box."""
    frames = red_row_under_the_shirt([cover] * 5, first_seed=3)

    def shift_of(**kw) -> np.ndarray:
        out = red_xs(frames, **kw)
        # (The first covered frame may read as two boxes: a third of a box is gone, and no counts are known.)
        assert len(out[2]) == len(out[-1]) == 3
        return (np.array(out[-1]) - np.array(out[2])) / _ROW_SIDE  # shift from the last whole frame, in sides

    shift = shift_of()
    assert np.all(np.abs(shift[:2]) < 0.03)
    assert shift[2] == pytest.approx(-cover / 2, abs=0.05)
    plain = shift_of(whole_split_sse_tol=-1.0)
    assert abs(plain[1]) > abs(shift[1]) + 0.025


def test_a_row_read_as_fewer_boxes_under_a_deep_cover_keeps_its_whole_split():
    """The shirt over a quarter, then over 60 % of the right box (its centre hidden: the row reads as
    two boxes), then a quarter again: the two boxes still whole are back at their whole centres, not
    at those of the two-box split made while the third was mostly hidden."""
    out = red_xs(red_row_under_the_shirt([0.25, 0.6, 0.6, 0.25, 0.25], first_seed=10))
    assert [len(x) for x in out[3:]] == [3, 2, 2, 3, 3]
    shift = (np.array(out[-1]) - np.array(out[2])) / _ROW_SIDE
    assert np.all(np.abs(shift[:2]) < 0.03)


@pytest.mark.parametrize("scale", [1, 3])  # x3: found on a coarser scale than measured (member masks)
@pytest.mark.parametrize("angle_deg", [0.0, 20.0, 40.0])
@pytest.mark.parametrize(("cover", "arms"), [(0.3, False), (0.5, False), (0.3, True)])
def test_partly_hidden_box_is_a_partial_view_that_admits_its_centre(scale, angle_deg, cover, arms):
    size, arena = (640 * scale, 480 * scale), (320.0 * scale, 240.0 * scale, 200.0 * scale)
    side = 0.07 * 400 * scale
    pw = 0.34 * 200 * scale
    px, py = 300.0 * scale, 200.0 * scale  # off the arena's centre line, so a flipped axis shows
    # The shirt ellipse's right edge (0.39 pw from its centre) hides about `cover` of the box's width;
    # with arms, two arms reach across the box as well and may cut its visible part in pieces.
    bx = px + 0.39 * pw + (0.5 - cover) * side
    img = draw(size, arena, [("red", bx, py, side, angle_deg), ("green", 420.0 * scale, 130.0 * scale, side, angle_deg),
                             ("blue", 430.0 * scale, 330.0 * scale, side, 30.0)], person=(px, py, pw),
               arms_to=(bx + 0.6 * side, py) if arms else None)
    det = detector(arena, box_side_m=side * 1.5 / arena[2])
    dets = det.detect(img, frame=0, t_ns=0)
    (red,) = [d for d in dets if d.color == "red"]
    assert red.partial is not None
    assert all(d.partial is None for d in dets if d.color != "red")
    m = det.arena.m_per_px
    true_m = det.arena.px_to_world(np.array([[bx, py]]))[0]
    side_m = side * m
    # Every hull point lies on the drawn square (its anti-aliased rim included), in world metres.
    a = math.radians(angle_deg)
    u, v = np.array([math.cos(a), -math.sin(a)]), np.array([math.sin(a), math.cos(a)])  # image axes in the world
    hull = np.array(red.partial.hull_m) - true_m
    assert np.abs(hull @ u).max() <= 0.5 * side_m + 1.5 * m * scale
    assert np.abs(hull @ v).max() <= 0.5 * side_m + 1.5 * m * scale
    # The centroid sits about cover/2 of a side off the centre; a square of the box's extent at its
    # true angle holds the view with its centre there, and from a reference on the hidden side
    # (where the box was last measured, were it pushed from there) the least motion lands there
    # (with the hands over its far edge too, the view allows a square farther back: not checked).
    off_centroid = math.hypot(red.xy_m[0] - true_m[0], red.xy_m[1] - true_m[1])
    assert off_centroid > 0.25 * cover * side_m
    refs = [true_m] if arms else [true_m, true_m - np.array([0.6 * side_m, 0.0])]
    for ref in refs:
        got = nearest_centre(red.partial, (float(ref[0]), float(ref[1])))
        assert got is not None and math.dist(got, true_m) < 0.1 * side_m
    # A whole box's extent: its side and a pixel and a half of slack (a box is 14 work pixels here).
    assert side_m < red.partial.max_extent_m < 1.15 * side_m


def test_partial_views_off_gives_plain_centroids():
    size, arena = (640, 480), (320.0, 240.0, 200.0)
    side, pw = 0.07 * 400, 0.34 * 200
    img = draw(size, arena, [("red", 300.0 + 0.39 * pw, 240.0, side, 0.0)], person=(300.0, 240.0, pw))
    det = BoxDetector(DetectionParams(partial_below_area=0.0), arena_from_override(*arena, radius_m=1.5),
                      box_side_m=side * 1.5 / arena[2])
    (red,) = det.detect(img, frame=0, t_ns=0)
    assert red.partial is None


def test_a_box_cut_in_pieces_by_arms_is_one_partial_view_holding_every_piece():
    # Found on a coarser scale than measured (x3): the blob's member mask holds the pieces that the
    # two arms across it leave, and the hull must hold them all, not only the largest.
    scale = 3
    size, arena = (640 * scale, 480 * scale), (320.0 * scale, 240.0 * scale, 200.0 * scale)
    side, pw = 0.07 * 400 * scale, 40.0 * scale
    bx, by = 330.0 * scale, 200.0 * scale
    img = draw(size, arena, [("red", bx, by, side, 0.0), ("green", 420.0 * scale, 130.0 * scale, side, 0.0)],
               person=(bx - 0.3 * side - 0.39 * pw, by, pw), arms_to=(bx + side, by))
    det = detector(arena, box_side_m=side * 1.5 / arena[2])
    (red,) = [d for d in det.detect(img, frame=0, t_ns=0) if d.color == "red"]
    assert red.partial is not None
    true_m = det.arena.px_to_world(np.array([[bx, by]]))[0]
    side_m = side * det.arena.m_per_px
    hull = np.array(red.partial.hull_m)
    # The strips above and below the arms both show: the hull spans about the whole side across them.
    assert np.ptp(hull[:, 1]) > 0.85 * side_m
    for dy in (-1.0, 1.0):
        got = nearest_centre(red.partial, (float(true_m[0]), float(true_m[1] + dy * side_m)))
        assert got is not None and abs(got[1] - true_m[1]) < 0.1 * side_m


def red_pushed_into_a_lone_red(cover: float, **kw):
    """A red box pushed right into a lone red one with the person behind it, the shirt over `cover`
    of its side: after three frames without the person, frames with the gap closing (0.6, 0.3
    sides), then touching (two frames). -> (red detections per frame, sorted by x; the boxes'
    true x per frame; side px)."""
    size, arena, side, by = (640, 480), (320.0, 240.0, 200.0), _ROW_SIDE, 240.0
    x_known = 330.0
    pw = 0.34 * 200
    det = BoxDetector(DetectionParams(**kw), arena_from_override(*arena, radius_m=1.5))
    out, truth = [], []
    for k, gap in enumerate([2.0, 2.0, 2.0, 0.6, 0.3, 0.0, 0.0]):
        x_pushed = x_known - (1.0 + gap) * side
        boxes = [("red", x_pushed, by, side, 0.0), ("red", x_known, by, side, 0.0)]
        boxes += [("green", 250.0 + 60 * j, 130.0, side, 10.0 * j) for j in range(3)]
        # Three frames with the person away, to learn the single-box area from, then behind the box.
        person = (x_pushed - 0.5 * side + cover * side - 0.39 * pw, by, pw) if k >= 3 else None
        dets = det.detect(draw(size, arena, boxes, person=person, seed=20 + k), frame=k, t_ns=k)
        out.append(sorted((d for d in dets if d.color == "red"), key=lambda d: d.xy_px[0]))
        truth.append((x_pushed, x_known))
    return out, truth, side


@pytest.mark.parametrize("cover", [0.25, 0.35])  # (deeper, the pair's area rounds to one box)
def test_a_box_pushed_into_a_lone_box_keeps_that_box_s_pixels_and_shows_as_a_partial_view(cover):
    """Touching, the two reds merge. The lone one was seen whole on its own and is still all there:
    it keeps its pixels and centre, and the pushed one gets what shows of it, a partial view whose
    square from where it was last (behind, where the person pushes from) lands on its centre.
    Plain k-means shares the hidden part's loss between the two: the lone box's centre moves."""
    dets, truth, side = red_pushed_into_a_lone_red(cover)
    det_plain, _, _ = red_pushed_into_a_lone_red(cover, whole_split_sse_tol=-1.0)
    m = 1.5 / 200.0
    for k in (5, 6):
        pushed, known = dets[k]
        assert abs(known.xy_px[0] - truth[k][1]) < 0.03 * side
        assert pushed.partial is not None
        # Its centroid is off by about half the cover; the squares holding the view admit its centre,
        # and from its place a frame before (0.3 sides behind) the least motion lands there, up to
        # the extent's slack for the outline (1.5 work pixels, 0.11 sides here).
        assert abs(pushed.xy_px[0] - truth[k][0]) > 0.3 * cover * side
        true_m = ((truth[k][0] - 320.0) * m, 0.0)
        assert math.dist(nearest_centre(pushed.partial, true_m), true_m) < 1e-9
        behind = nearest_centre(pushed.partial, ((truth[4][0] - 320.0) * m, 0.0))
        assert math.dist(behind, true_m) < 0.12 * side * m
        plain_pushed, plain_known = det_plain[k]
        assert abs(plain_known.xy_px[0] - truth[k][1]) > 0.04 * side
        assert plain_pushed.partial is None
