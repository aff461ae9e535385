"""Overhead renderer: video round trips, box geometry and colour, occlusion, arena edge, validation."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.errors import BoxIntentError, ConfigError
from pipeline.records import ArenaCalibration
from recordings.render import BOX_HUE_DEG, RenderParams, SceneRenderer, write_video
from recordings.truth import BoxSpec, GoalSegment, SceneTruth

RADIUS_M = 1.5
# Far from every box placed below, inside the arena.
PARKED_XY_M = (-0.75 * RADIUS_M, -0.35 * RADIUS_M)


def make_truth(
    boxes: list[tuple[str, tuple[float, float], float, float]],
    person_xy_m: np.ndarray,
    heading_rad: np.ndarray,
    *,
    pushing: np.ndarray | None = None,
    target: np.ndarray | None = None,
    radius_m: float = RADIUS_M,
) -> SceneTruth:
    """Static boxes given as (colour, xy_m, side_m, angle_rad); person path (T,2), heading (T,)."""
    person_xy_m = np.asarray(person_xy_m, dtype=float).reshape(-1, 2)
    t = person_xy_m.shape[0]
    n = len(boxes)
    box_xy = np.zeros((t, n, 2))
    box_ang = np.zeros((t, n))
    for i, (_, xy, _, ang) in enumerate(boxes):
        box_xy[:, i] = xy
        box_ang[:, i] = ang
    return SceneTruth(
        seed=0,
        rate_hz=15.0,
        arena_radius_m=radius_m,
        wall_thickness_m=0.04 * radius_m,
        boxes=[BoxSpec(i, c, side) for i, (c, _, side, _) in enumerate(boxes)],
        t_s=np.arange(t) / 15.0,
        box_xy_m=box_xy,
        box_angle_rad=box_ang,
        person_xy_m=person_xy_m,
        person_heading_rad=np.asarray(heading_rad, dtype=float).reshape(t),
        person_target_box=np.full(t, -1) if target is None else np.asarray(target, dtype=int),
        pushing=np.zeros(t, bool) if pushing is None else np.asarray(pushing, dtype=bool),
        goal_index=np.zeros(t, int),
        goal_segments=[GoalSegment("to-line", 0.0, t / 15.0, 0.0)],
        pushes=[],
    )


def spread_boxes(radius_m: float = RADIUS_M) -> list[tuple[str, tuple[float, float], float, float]]:
    """Nine boxes of every colour, sizes across 10-18 % of the radius, one close to the wall."""
    r = radius_m
    return [
        ("red", (0.0, 0.0), 0.12 * r, 0.0),
        ("green", (0.45 * r, 0.1 * r), 0.14 * r, 0.4),
        ("blue", (-0.35 * r, 0.4 * r), 0.10 * r, 1.1),
        ("red", (0.2 * r, -0.55 * r), 0.18 * r, 0.7),
        ("green", (-0.3 * r, -0.1 * r), 0.11 * r, 0.2),
        ("blue", (0.15 * r, 0.55 * r), 0.16 * r, 0.0),
        ("red", (-0.1 * r, 0.82 * r), 0.10 * r, 0.3),
        ("green", (0.82 * r, -0.25 * r), 0.10 * r, 0.9),
        ("blue", (0.55 * r, -0.2 * r), 0.12 * r, 0.5),
    ]


def walking_person(t: int) -> tuple[np.ndarray, np.ndarray]:
    xy = np.array(PARKED_XY_M) + np.outer(np.linspace(0.0, 0.05, t), [1.0, 0.0])
    return xy, np.full(t, 0.3)


def hsv_deg(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H,W,3) BGR uint8 -> hue degrees [0,360), saturation and value in [0,1]."""
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV_FULL).astype(float)
    return hsv[..., 0] * 360.0 / 256.0, hsv[..., 1] / 255.0, hsv[..., 2] / 255.0


def hue_dist_deg(h: np.ndarray, ref: float) -> np.ndarray:
    return np.abs((np.asarray(h) - ref + 180.0) % 360.0 - 180.0)


def box_mask(frame: np.ndarray, color: str, hue_tol_deg: float = 25.0) -> np.ndarray:
    """(H,W) bool: pixels saturated and bright enough to be box paint of `color`."""
    h, s, v = hsv_deg(frame)
    return (hue_dist_deg(h, BOX_HUE_DEG[color]) < hue_tol_deg) & (s > 0.45) & (v > 0.25)


# ---- video files -------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
@pytest.mark.parametrize("size", [(320, 240), (1280, 720)])
def test_video_reads_back_with_frame_count_size_and_fps(tmp_path: Path, suffix: str, size: tuple[int, int]):
    t = 9
    truth = make_truth(spread_boxes(), *walking_person(t))
    path = tmp_path / f"scene{suffix}"
    info = write_video(truth, path, size=size, fps=12.0, seed=4, progress=False)

    assert info.file == path.name
    assert (info.width, info.height) == size
    assert info.fps == 12.0
    renderer = SceneRenderer(truth, size=size, seed=4)
    assert info.arena_px == renderer.arena_px

    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened()
    assert int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == size[0]
    assert int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == size[1]
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(12.0, abs=0.01)
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == t
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == t
    # The decoded content is the rendered frame up to codec loss.
    for k in (0, t - 1):
        err = np.abs(frames[k].astype(float) - renderer.render(k).astype(float)).mean()
        assert err < 6.0


def test_write_video_rejects_unknown_suffix_bad_fps_and_unopenable_path(tmp_path: Path):
    truth = make_truth(spread_boxes(), *walking_person(3))
    with pytest.raises(BoxIntentError, match="suffix"):
        write_video(truth, tmp_path / "scene.mkv", progress=False)
    for fps in (5.0, 31.0, True):
        with pytest.raises(ConfigError, match="fps"):
            write_video(truth, tmp_path / "scene.mp4", fps=fps, progress=False)
    with pytest.raises(BoxIntentError):
        write_video(truth, tmp_path / "missing_dir" / "scene.avi", progress=False)


# ---- geometry and colour -----------------------------------------------------------------------

GEOMETRY_CASES = [
    ((640, 480), RenderParams()),
    ((1280, 720), RenderParams(arena_radius_frac_h=0.35, arena_center_offset_frac=(0.12, -0.04))),
    ((320, 240), RenderParams(light_gradient=0.25, vignette=0.2, noise_std=6.0, jpeg_quality=70)),
    ((800, 600), RenderParams(arena_radius_frac_h=0.48, hue_jitter_deg=10.0, outline_px=0)),
]


@pytest.mark.parametrize(("size", "params"), GEOMETRY_CASES)
def test_arena_px_follows_params(size: tuple[int, int], params: RenderParams):
    w, h = size
    truth = make_truth(spread_boxes(), *walking_person(2))
    cx, cy, r = SceneRenderer(truth, size=size, params=params).arena_px
    assert r == pytest.approx(params.arena_radius_frac_h * h)
    assert cx == pytest.approx((w - 1) / 2 + params.arena_center_offset_frac[0] * h)
    assert cy == pytest.approx((h - 1) / 2 + params.arena_center_offset_frac[1] * h)


@pytest.mark.parametrize(("size", "params"), GEOMETRY_CASES)
@pytest.mark.parametrize("seed", [0, 7])
def test_boxes_appear_at_projected_positions_in_their_colour(size: tuple[int, int], params: RenderParams, seed: int):
    specs = spread_boxes()
    truth = make_truth(specs, *walking_person(2))
    renderer = SceneRenderer(truth, size=size, params=params, seed=seed)
    frame = renderer.render(1)
    cal = ArenaCalibration(*renderer.arena_px, RADIUS_M)
    centres = cal.world_to_px(np.array([xy for _, xy, _, _ in specs]))
    hue, sat, val = hsv_deg(cv2.medianBlur(frame, 3))
    side_px = np.array([side for _, _, side, _ in specs]) / cal.m_per_px
    # Lighting and noise move the hue a few degrees; JPEG's half-resolution chroma more on small boxes.
    hue_tol = params.hue_jitter_deg + (8.0 if params.jpeg_quality is None else 15.0)
    for i, (color, _, _, _) in enumerate(specs):
        x, y = np.round(centres[i]).astype(int)
        assert hue_dist_deg(hue[y, x], BOX_HUE_DEG[color]) <= hue_tol, (i, color)
        assert sat[y, x] >= 0.45, (i, color)
        assert val[y, x] >= 0.3, (i, color)
        # The blob of that colour around the centre is centred on the projection and has the box's area.
        n, labels, stats, cents = cv2.connectedComponentsWithStats(box_mask(frame, color).astype(np.uint8))
        lab = labels[y, x]
        assert lab != 0
        assert np.hypot(*(cents[lab] - centres[i])) < 1.0, (i, color)
        # Anti-aliased edges and the outline make the blob up to a pixel larger or smaller all round.
        assert (side_px[i] - 2) ** 2 <= stats[lab, cv2.CC_STAT_AREA] <= (side_px[i] + 2) ** 2
    # The floor is unsaturated where nothing is drawn.
    fx, fy = np.round(cal.world_to_px(np.array([[0.3 * RADIUS_M, 0.3 * RADIUS_M]]))[0]).astype(int)
    assert sat[fy, fx] < 0.2


def test_box_colours_differ_between_boxes_and_stay_in_range():
    specs = [(c, (0.25 * i - 0.75, 0.0), 0.15, 0.0) for i, c in enumerate(["red", "green", "blue"] * 2)]
    truth = make_truth(specs, *walking_person(1))
    params = RenderParams()
    renderer = SceneRenderer(truth, size=(640, 480), params=params, seed=3)
    assert len(set(renderer.box_bgr)) == len(specs)
    for (color, *_), bgr in zip(specs, renderer.box_bgr, strict=True):
        h, s, v = hsv_deg(np.array([[bgr]], dtype=np.uint8))
        assert hue_dist_deg(h[0, 0], BOX_HUE_DEG[color]) <= params.hue_jitter_deg + 1.5
        assert params.sat_range[0] - 0.01 <= s[0, 0] <= params.sat_range[1] + 0.01
        assert params.val_range[0] - 0.01 <= v[0, 0] <= params.val_range[1] + 0.01


# ---- the person ----------------------------------------------------------------------------------


@pytest.mark.parametrize("side_r", [0.10, 0.18])
@pytest.mark.parametrize("box_angle", [0.0, math.pi / 4])
@pytest.mark.parametrize("heading", [0.0, 1.0, math.pi / 2])
def test_person_standing_on_a_box_hides_it(side_r: float, box_angle: float, heading: float):
    box_xy = (0.2 * RADIUS_M, 0.1 * RADIUS_M)
    specs = [("red", box_xy, side_r * RADIUS_M, box_angle)]
    person = np.array([PARKED_XY_M, box_xy])
    truth = make_truth(specs, person, np.full(2, heading))
    renderer = SceneRenderer(truth, size=(640, 480), seed=2)
    side_px = side_r * RADIUS_M / renderer.calibration.m_per_px
    visible = box_mask(renderer.render(0), "red").sum()
    assert (side_px - 2) ** 2 <= visible <= (side_px + 2) ** 2
    assert box_mask(renderer.render(1), "red").sum() == 0


@pytest.mark.parametrize("arms", ["skin", "sleeve"])
@pytest.mark.parametrize("seed", range(6))
def test_person_is_never_box_coloured(arms: str, seed: int):
    t = 4
    xy = np.array([[0.0, 0.0], [0.3, 0.2], [-0.4, 0.5], [0.6, -0.6]])
    truth = make_truth([], xy, np.linspace(0.0, 5.0, t))
    renderer = SceneRenderer(truth, size=(640, 480), params=RenderParams(arms=arms), seed=seed)
    for k in range(t):
        # A 3x3 median, as any colour detector would apply, removes single noisy pixels.
        _, sat, val = hsv_deg(cv2.medianBlur(renderer.render(k), 3))
        assert int(((sat > 0.45) & (val > 0.25)).sum()) == 0


def test_arms_reach_the_target_box_while_pushing():
    side = 0.14 * RADIUS_M
    box_xy = np.array([0.3, 0.2])
    heading = 0.6
    fwd = np.array([math.cos(heading), math.sin(heading)])
    params = RenderParams(noise_std=0.0)
    depth = params.person_depth_ratio * params.person_scale * RADIUS_M
    # Person behind the box with a clear gap between torso front and the box's near face.
    person_xy = box_xy - fwd * (side / 2 + depth / 2 + 0.1)
    specs = [("green", tuple(box_xy), side, heading)]
    truth = make_truth(
        specs, np.array([person_xy, person_xy]), np.full(2, heading), pushing=[False, True], target=[0, 0]
    )
    renderer = SceneRenderer(truth, size=(640, 480), params=params, seed=1)
    changed = np.any(renderer.render(0) != renderer.render(1), axis=2)
    ys, xs = np.nonzero(np.ones_like(changed))
    world = renderer.calibration.px_to_world(np.column_stack((xs, ys))) - box_xy
    along = (world @ fwd).reshape(changed.shape)
    across = (world @ np.array([-fwd[1], fwd[0]])).reshape(changed.shape)
    near_face = (np.abs(along + side / 2) < 0.03) & (np.abs(across) < side / 2)
    far_half = (along > 0.1 * side) & (np.abs(across) < side)
    assert changed[near_face].sum() > 0
    assert changed[far_half].sum() == 0


# ---- arena edge -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("size", "params"), GEOMETRY_CASES)
def test_floor_edge_in_the_frame_matches_arena_px(size: tuple[int, int], params: RenderParams):
    truth = make_truth([], np.array([[0.0, 0.0]]), np.zeros(1))
    renderer = SceneRenderer(truth, size=size, params=params, seed=5)
    grey = cv2.cvtColor(renderer.render(0), cv2.COLOR_BGR2GRAY).astype(np.float32)
    cx, cy, r = renderer.arena_px
    wall_px = 0.04 * r
    radii = np.arange(0.8 * r, r + 0.5 * wall_px, 0.1, dtype=np.float32)
    edges = []
    for ang in np.linspace(0.0, 2 * math.pi, 24, endpoint=False):
        mx = (cx + radii * math.cos(ang)).reshape(1, -1)
        my = (cy + radii * math.sin(ang)).reshape(1, -1)
        profile = cv2.remap(grey, mx, my, cv2.INTER_LINEAR).ravel()
        floor = np.median(profile[radii < 0.95 * r])
        wall = np.median(profile[radii > r + 0.25 * wall_px])
        assert floor - wall > 20.0  # the floor is lighter than the wall by default
        below = np.nonzero(profile < (floor + wall) / 2)[0]
        edges.append(radii[below[0]])
    edges = np.array(edges)
    assert np.all(np.abs(edges - r) < 1.5)
    assert abs(edges.mean() - r) < 0.5


# ---- determinism ------------------------------------------------------------------------------------


def test_same_inputs_give_identical_frames_in_any_order():
    t = 5
    truth = make_truth(spread_boxes(), *walking_person(t))
    params = RenderParams(jpeg_quality=80)
    a = SceneRenderer(truth, size=(640, 480), params=params, seed=11)
    b = SceneRenderer(truth, size=(640, 480), params=params, seed=11)
    forward = [a.render(k) for k in range(t)]
    backward = [b.render(k) for k in reversed(range(t))][::-1]
    for fa, fb in zip(forward, backward, strict=True):
        assert np.array_equal(fa, fb)
    other = SceneRenderer(truth, size=(640, 480), params=params, seed=12)
    assert not np.array_equal(forward[0], other.render(0))
    # Sensor noise changes between frames even when nothing moves.
    assert not np.array_equal(forward[1], forward[2])


# ---- validation -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"arena_radius_frac_h": 0.29}, "arena_radius_frac_h"),
        ({"arena_radius_frac_h": 0.51}, "arena_radius_frac_h"),
        ({"arena_center_offset_frac": (0.0, 0.1)}, "arena_center_offset_frac"),
        ({"arena_center_offset_frac": (0.0,)}, "arena_center_offset_frac"),
        ({"wall_thickness_frac_r": 0.5}, "wall_thickness_frac_r"),
        ({"floor_bgr": (300, 0, 0)}, "floor_bgr"),
        ({"wall_bgr": (176, 182, 190)}, "wall_bgr"),
        ({"outside_bgr": (1, 2)}, "outside_bgr"),
        ({"floor_texture_std": -1.0}, "floor_texture_std"),
        ({"light_gradient": 0.3}, "light_gradient"),
        ({"vignette": 0.5}, "vignette"),
        ({"light_bgr": (1.0, 2.0, 1.0)}, "light_bgr"),
        ({"light_bgr": (1.0, 1.0)}, "light_bgr"),
        ({"noise_std": 20.0}, "noise_std"),
        ({"hue_jitter_deg": 11.0}, "hue_jitter_deg"),
        ({"sat_range": (0.4, 0.9)}, "sat_range"),
        ({"sat_range": (0.9, 0.6)}, "sat_range"),
        ({"val_range": (0.3, 0.9)}, "val_range"),
        ({"outline_px": 1.5}, "outline_px"),
        ({"jpeg_quality": 5}, "jpeg_quality"),
        ({"person_scale": 0.1}, "person_scale"),
        ({"person_depth_ratio": 1.5}, "person_depth_ratio"),
        ({"shirt_sat_max": 0.6}, "shirt_sat_max"),
        ({"skin_sat_range": (0.3, 0.5)}, "skin_sat_range"),
        ({"arms": "tentacles"}, "arms"),
    ],
)
def test_invalid_params_name_the_key(changes: dict, key: str):
    with pytest.raises(ConfigError, match=key):
        replace(RenderParams(), **changes)


def test_a_tinted_light_scales_each_channel_of_the_white_lit_frame():
    truth = make_truth([], np.zeros((1, 2)), np.zeros(1))
    plain = replace(RenderParams(), noise_std=0.0, floor_texture_std=0.0)
    light = (0.9, 1.2, 0.8)
    white = SceneRenderer(truth, size=(320, 240), params=plain, seed=4).render(0).astype(float)
    tinted = SceneRenderer(truth, size=(320, 240), params=replace(plain, light_bgr=light), seed=4).render(0)
    expected = np.clip(white * np.array(light), 0, 255)
    # The lighting gain is stored in 1/128 steps: within that and the rounding of both frames.
    assert np.max(np.abs(tinted - expected)) <= 0.01 * 255 + 1.5
    assert np.mean(tinted[..., 1]) > 1.1 * np.mean(white[..., 1])


def test_params_from_a_config_file_accept_lists():
    params = RenderParams(arena_center_offset_frac=[0.05, 0.0], floor_bgr=[170, 175, 180], sat_range=[0.6, 0.8])
    assert params == replace(
        RenderParams(), arena_center_offset_frac=(0.05, 0.0), floor_bgr=(170, 175, 180), sat_range=(0.6, 0.8)
    )


@pytest.mark.parametrize("size", [(319, 240), (640, 239), (1921, 1080), (640.0, 480), (640,), (333, 250), (640, 481)])
def test_invalid_size_is_rejected(size):
    truth = make_truth([], np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(ConfigError, match="size"):
        SceneRenderer(truth, size=size)


def test_arena_that_does_not_fit_horizontally_is_rejected():
    truth = make_truth([], np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(ConfigError, match="arena_center_offset_frac"):
        SceneRenderer(truth, size=(400, 1080))
    with pytest.raises(ConfigError, match="arena_center_offset_frac"):
        SceneRenderer(truth, size=(640, 480), params=RenderParams(arena_center_offset_frac=(0.3, 0.0)))

