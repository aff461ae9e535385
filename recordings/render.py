"""Overhead-camera renderer for synthetic scenes: `SceneTruth` -> BGR frames -> video file.

The camera looks straight down on a circular arena: a light floor with faint texture, a wall ring
around it and a dark surround. Boxes are drawn as rotated filled squares in a per-box jittered
colour with a thin dark outline; the person is drawn on top (shirt ellipse across the shoulders,
dark head, arms reaching for the target box while pushing), so a person standing over a box hides
it. A smooth lighting gradient, a slight vignette, sensor noise and an optional JPEG round trip
make the frames less clean than the drawing.

Everything that does not change between frames (background, lighting gain, a bank of noise,
per-frame noise offsets, colours) is computed once in `SceneRenderer.__init__`; `render(k)` only
copies, draws a few polygons and applies three whole-frame OpenCV operations. The same truth,
size, parameters and seed give identical frames.

Pixel convention: integer pixel coordinates are pixel centres, x right, y down (OpenCV drawing
and `pipeline.records.ArenaCalibration` agree on this).
"""

from __future__ import annotations

import colorsys
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from pipeline.errors import BoxIntentError, ConfigError
from pipeline.records import ArenaCalibration
from recordings.truth import SceneTruth, VideoInfo

# Base hue of each box colour in degrees (HSV hue circle).
BOX_HUE_DEG: dict[str, float] = {"red": 0.0, "green": 120.0, "blue": 240.0}

MIN_SIZE: tuple[int, int] = (320, 240)
MAX_SIZE: tuple[int, int] = (1920, 1080)
FPS_RANGE: tuple[float, float] = (10.0, 30.0)
VIDEO_CODECS: dict[str, str] = {".mp4": "mp4v", ".avi": "MJPG"}
ARM_STYLES: tuple[str, ...] = ("skin", "sleeve", "random")

# Fixed-point precision for OpenCV drawing: coordinates carry 4 fractional bits.
_SHIFT = 4
_ONE = 1 << _SHIFT
# Lighting gain is stored as uint8 with 1.0 == 128 so cv2.multiply applies it in one pass.
_GAIN_ONE = 128.0
# Independent random streams, so changing one knob does not reshuffle unrelated randomness.
_STREAM_BACKGROUND, _STREAM_LIGHT, _STREAM_NOISE, _STREAM_BOXES, _STREAM_PERSON = range(5)


_TUPLE_FIELDS: tuple[str, ...] = (
    "arena_center_offset_frac",
    "floor_bgr",
    "wall_bgr",
    "outside_bgr",
    "light_bgr",
    "sat_range",
    "val_range",
    "shirt_val_range",
    "skin_sat_range",
    "skin_hue_range_deg",
)


def _fail(key: str, value: object, allowed: str) -> ConfigError:
    return ConfigError(f"render.{key} = {value!r} is not allowed; expected {allowed}")


def _check_range(key: str, value: float, lo: float, hi: float) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool) or not (lo <= value <= hi):
        raise _fail(key, value, f"a number in [{lo}, {hi}]")


def _check_interval(key: str, value: tuple[float, float], lo: float, hi: float) -> None:
    ok = (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and lo <= value[0] <= value[1] <= hi
    )
    if not ok:
        raise _fail(key, value, f"(low, high) with {lo} <= low <= high <= {hi}")


def _check_bgr(key: str, value: tuple[int, int, int]) -> None:
    ok = (
        isinstance(value, tuple)
        and len(value) == 3
        and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in value)
    )
    if not ok:
        raise _fail(key, value, "a (b, g, r) tuple of three integers in [0, 255]")


@dataclass(frozen=True, slots=True)
class RenderParams:
    """Realism knobs of the overhead renderer.

    Fractions: `_frac_h` of the frame height, `_frac_r` of the floor radius in pixels. Colours
    are (b, g, r) 0-255; saturation and value ("brightness") are HSV in [0, 1]; noise and
    texture standard deviations are in grey levels (0-255 scale).
    """

    # Floor-edge radius (floor meets wall) in pixels / frame height.
    arena_radius_frac_h: float = 0.42
    # (x right, y down) offset of the arena centre from the frame centre, in frame heights.
    arena_center_offset_frac: tuple[float, float] = (0.0, 0.0)
    # Wall ring thickness / floor radius; None takes it from the truth's wall_thickness_m.
    wall_thickness_frac_r: float | None = None
    floor_bgr: tuple[int, int, int] = (176, 182, 186)
    wall_bgr: tuple[int, int, int] = (96, 100, 104)
    outside_bgr: tuple[int, int, int] = (46, 48, 50)
    floor_texture_std: float = 4.0
    # Peak relative amplitude of the linear lighting ramp (gain 1 +- light_gradient), random direction.
    light_gradient: float = 0.15
    # Relative darkening at the frame corners (gain 1 - vignette * (rho / rho_corner)^2).
    vignette: float = 0.08
    # Colour of the light as (b, g, r) gains on the whole image: (1, 1, 1) is white light; e.g.
    # (0.9, 1.15, 0.9) a green fluorescent cast, (0.7, 0.92, 1.25) a tungsten lamp.
    light_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    noise_std: float = 3.0
    hue_jitter_deg: float = 6.0
    sat_range: tuple[float, float] = (0.6, 0.95)
    val_range: tuple[float, float] = (0.5, 0.9)
    outline_px: int = 1
    jpeg_quality: int | None = None
    # Shoulder width of the person (body ellipse's long axis, across the heading) / arena radius.
    person_scale: float = 0.34
    # Body depth along the heading / shoulder width.
    person_depth_ratio: float = 0.78
    shirt_sat_max: float = 0.3
    shirt_val_range: tuple[float, float] = (0.25, 0.75)
    head_val_max: float = 0.25
    skin_sat_range: tuple[float, float] = (0.15, 0.35)
    skin_hue_range_deg: tuple[float, float] = (15.0, 32.0)
    # "skin": bare arms; "sleeve": arms in the shirt colour; "random": chosen per seed.
    arms: str = "random"

    def __post_init__(self) -> None:
        # A TOML/JSON config gives lists; keep the dataclass hashable and comparable with tuples.
        for key in _TUPLE_FIELDS:
            value = getattr(self, key)
            if isinstance(value, list):
                object.__setattr__(self, key, tuple(value))
        _check_range("arena_radius_frac_h", self.arena_radius_frac_h, 0.3, 0.5)
        off = self.arena_center_offset_frac
        if not (
            isinstance(off, tuple)
            and len(off) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in off)
        ):
            raise _fail("arena_center_offset_frac", off, "an (x, y) tuple of two numbers")
        if abs(off[1]) + self.arena_radius_frac_h > 0.5:
            raise _fail(
                "arena_center_offset_frac",
                off,
                f"|y| <= {0.5 - self.arena_radius_frac_h:.3f} so the floor stays in view "
                f"(arena_radius_frac_h = {self.arena_radius_frac_h})",
            )
        if abs(off[0]) > 0.5:
            raise _fail("arena_center_offset_frac", off, "|x| <= 0.5")
        if self.wall_thickness_frac_r is not None:
            _check_range("wall_thickness_frac_r", self.wall_thickness_frac_r, 0.01, 0.12)
        for key in ("floor_bgr", "wall_bgr", "outside_bgr"):
            _check_bgr(key, getattr(self, key))
        contrast = abs(sum(self.floor_bgr) - sum(self.wall_bgr)) / 3.0
        if contrast < 20.0:
            raise _fail("wall_bgr", self.wall_bgr, "a mean grey level at least 20 above or below floor_bgr's")
        _check_range("floor_texture_std", self.floor_texture_std, 0.0, 20.0)
        _check_range("light_gradient", self.light_gradient, 0.0, 0.25)
        _check_range("vignette", self.vignette, 0.0, 0.3)
        light = self.light_bgr
        if not (
            isinstance(light, tuple) and len(light) == 3
            and all(isinstance(v, int | float) and not isinstance(v, bool) and 0.5 <= v <= 1.5 for v in light)
        ):
            raise _fail("light_bgr", light, "a (b, g, r) tuple of three gains in [0.5, 1.5]")
        _check_range("noise_std", self.noise_std, 0.0, 15.0)
        _check_range("hue_jitter_deg", self.hue_jitter_deg, 0.0, 10.0)
        _check_interval("sat_range", self.sat_range, 0.5, 1.0)
        _check_interval("val_range", self.val_range, 0.4, 1.0)
        if not isinstance(self.outline_px, int) or isinstance(self.outline_px, bool) or not (0 <= self.outline_px <= 4):
            raise _fail("outline_px", self.outline_px, "an integer in [0, 4] (0 disables)")
        if self.jpeg_quality is not None and (
            not isinstance(self.jpeg_quality, int)
            or isinstance(self.jpeg_quality, bool)
            or not (20 <= self.jpeg_quality <= 100)
        ):
            raise _fail("jpeg_quality", self.jpeg_quality, "None (disabled) or an integer in [20, 100]")
        _check_range("person_scale", self.person_scale, 0.2, 0.5)
        _check_range("person_depth_ratio", self.person_depth_ratio, 0.5, 1.0)
        _check_range("shirt_sat_max", self.shirt_sat_max, 0.0, 0.35)
        _check_interval("shirt_val_range", self.shirt_val_range, 0.15, 0.85)
        _check_range("head_val_max", self.head_val_max, 0.05, 0.35)
        _check_interval("skin_sat_range", self.skin_sat_range, 0.05, 0.44)
        _check_interval("skin_hue_range_deg", self.skin_hue_range_deg, 10.0, 45.0)
        if self.arms not in ARM_STYLES:
            raise _fail("arms", self.arms, f"one of {ARM_STYLES}")


def _hsv_to_bgr(h_deg: float, s: float, v: float) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb((h_deg % 360.0) / 360.0, s, v)
    return (round(b * 255), round(g * 255), round(r * 255))


def _scaled(bgr: tuple[int, int, int], f: float) -> tuple[int, int, int]:
    return tuple(int(round(min(255.0, c * f))) for c in bgr)


def _fixed(xy_px: np.ndarray) -> np.ndarray:
    """(N,2) float pixels -> (N,2) int32 fixed-point coordinates for OpenCV's `shift` argument."""
    return np.round(np.asarray(xy_px) * _ONE).astype(np.int32)


def _smooth_field(rng: np.random.Generator, h: int, w: int, cell_px: int) -> np.ndarray:
    """(h,w) float32 zero-mean unit-std field varying over roughly `cell_px` pixels."""
    small = rng.standard_normal((h // cell_px + 3, w // cell_px + 3)).astype(np.float32)
    big = cv2.resize(small, (w + 2 * cell_px, h + 2 * cell_px), interpolation=cv2.INTER_CUBIC)
    field = big[cell_px : cell_px + h, cell_px : cell_px + w]
    return (field - field.mean()) / max(float(field.std()), 1e-6)


@dataclass(frozen=True, slots=True)
class _Person:
    shirt_bgr: tuple[int, int, int]
    outline_bgr: tuple[int, int, int]
    head_bgr: tuple[int, int, int]
    skin_bgr: tuple[int, int, int]
    arm_bgr: tuple[int, int, int]


class SceneRenderer:
    """Renders frame `k` of a `SceneTruth` as seen by an overhead camera.

    `size` is (width, height) in pixels, 320x240 to 1920x1080. `seed` drives every random
    appearance choice (colour jitter, lighting direction, texture, noise, person's clothes).
    """

    def __init__(
        self,
        truth: SceneTruth,
        *,
        size: tuple[int, int],
        params: RenderParams | None = None,
        seed: int = 0,
    ) -> None:
        self.truth = truth
        self.params = params if params is not None else RenderParams()
        self.seed = int(seed)
        self.width, self.height = check_size(size)
        p = self.params
        w, h = self.width, self.height

        r_px = p.arena_radius_frac_h * h
        cx = (w - 1) / 2.0 + p.arena_center_offset_frac[0] * h
        cy = (h - 1) / 2.0 + p.arena_center_offset_frac[1] * h
        if cx - r_px < 0 or cx + r_px > w - 1:
            raise _fail(
                "arena_center_offset_frac",
                p.arena_center_offset_frac,
                f"an x offset keeping the floor circle (arena_radius_frac_h = {p.arena_radius_frac_h}) "
                f"inside a {w}x{h} frame",
            )
        self._arena_px = (float(cx), float(cy), float(r_px))
        self.calibration = ArenaCalibration(cx, cy, r_px, float(truth.arena_radius_m))
        if p.wall_thickness_frac_r is not None:
            wall_frac = p.wall_thickness_frac_r
        elif truth.wall_thickness_m > 0:
            wall_frac = truth.wall_thickness_m / truth.arena_radius_m
        else:
            wall_frac = 0.04
        self._wall_px = max(2.0, wall_frac * r_px)

        seq = np.random.SeedSequence(self.seed)
        streams = [np.random.default_rng(s) for s in seq.spawn(5)]
        self._background = self._make_background(streams[_STREAM_BACKGROUND])
        self._gain = self._make_gain(streams[_STREAM_LIGHT])
        self._make_noise(streams[_STREAM_NOISE])
        self._box_bgr, self._box_outline_bgr = self._make_box_colours(streams[_STREAM_BOXES])
        self._person = self._make_person(streams[_STREAM_PERSON])
        self._box_index = {b.id: i for i, b in enumerate(truth.boxes)}

    @property
    def arena_px(self) -> tuple[float, float, float]:
        """(cx, cy, r) of the floor edge, where floor meets wall, in pixels."""
        return self._arena_px

    @property
    def box_bgr(self) -> tuple[tuple[int, int, int], ...]:
        """Fill colour of each box (in `truth.boxes` order) before lighting and noise."""
        return self._box_bgr

    # ---- one-off precomputation -------------------------------------------------------------

    def _make_background(self, rng: np.random.Generator) -> np.ndarray:
        p = self.params
        h, w = self.height, self.width
        cx, cy, r = self._arena_px
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        dist = np.hypot(xs - cx, ys - cy)
        # Coverage of each pixel by the floor disc / by floor+wall disc: a 1-px linear ramp is
        # the anti-aliased edge.
        in_floor = np.clip(r + 0.5 - dist, 0.0, 1.0)[..., None]
        in_arena = np.clip(r + self._wall_px + 0.5 - dist, 0.0, 1.0)[..., None]
        texture = 0.8 * _smooth_field(rng, h, w, max(4, h // 24)) + 0.6 * rng.standard_normal((h, w), dtype=np.float32)
        # 0.8^2 + 0.6^2 = 1, so the mix has unit std before scaling.
        texture *= p.floor_texture_std
        floor = np.asarray(p.floor_bgr, np.float32) + texture[..., None]
        wall = np.asarray(p.wall_bgr, np.float32) + 0.5 * texture[..., None]
        outside = np.asarray(p.outside_bgr, np.float32) + 0.5 * texture[..., None]
        img = in_floor * floor + (in_arena - in_floor) * wall + (1.0 - in_arena) * outside
        return np.clip(np.round(img), 0, 255).astype(np.uint8)

    def _make_gain(self, rng: np.random.Generator) -> np.ndarray | None:
        p = self.params
        white = all(v == 1.0 for v in p.light_bgr)
        if p.light_gradient == 0.0 and p.vignette == 0.0 and white:
            return None
        h, w = self.height, self.width
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        dx, dy = xs - (w - 1) / 2.0, ys - (h - 1) / 2.0
        half_diag = 0.5 * math.hypot(w, h)
        ang = rng.uniform(0.0, 2.0 * math.pi)
        ramp = (dx * math.cos(ang) + dy * math.sin(ang)) / half_diag  # in [-1, 1]
        rho2 = (dx * dx + dy * dy) / (half_diag * half_diag)
        gain = (1.0 + p.light_gradient * ramp) * (1.0 - p.vignette * rho2)
        if white:
            g8 = np.clip(np.round(gain * _GAIN_ONE), 0, 255).astype(np.uint8)
            return np.repeat(g8[..., None], 3, axis=2)
        tinted = gain[..., None] * np.asarray(p.light_bgr, np.float32)[None, None, :]
        return np.clip(np.round(tinted * _GAIN_ONE), 0, 255).astype(np.uint8)

    def _make_noise(self, rng: np.random.Generator) -> None:
        """A bank of Gaussian noise 1.5x the frame, split into its positive and negative parts.

        Each frame adds one crop at a random offset (and random sign), which costs two saturating
        uint8 operations instead of drawing fresh full-size noise.
        """
        p = self.params
        h, w = self.height, self.width
        t = max(self.truth.n_frames, 1)
        self._noise_pos: np.ndarray | None = None
        self._noise_neg: np.ndarray | None = None
        self._noise_offsets = np.zeros((t, 2), dtype=np.int64)
        self._noise_flip = np.zeros(t, dtype=bool)
        if p.noise_std == 0.0:
            return
        bh, bw = h + h // 2, w + w // 2
        bank = np.round(rng.standard_normal((bh, bw, 3), dtype=np.float32) * p.noise_std)
        self._noise_pos = np.clip(bank, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-bank, 0, 255).astype(np.uint8)
        self._noise_offsets = np.column_stack(
            (rng.integers(0, bh - h + 1, size=t), rng.integers(0, bw - w + 1, size=t))
        )
        self._noise_flip = rng.random(t) < 0.5

    def _make_box_colours(
        self, rng: np.random.Generator
    ) -> tuple[tuple[tuple[int, int, int], ...], tuple[tuple[int, int, int], ...]]:
        p = self.params
        fills, outlines = [], []
        for box in self.truth.boxes:
            hue = BOX_HUE_DEG[box.color] + rng.uniform(-p.hue_jitter_deg, p.hue_jitter_deg)
            sat = rng.uniform(*p.sat_range)
            val = rng.uniform(*p.val_range)
            fill = _hsv_to_bgr(hue, sat, val)
            fills.append(fill)
            outlines.append(_scaled(fill, 0.35))
        return tuple(fills), tuple(outlines)

    def _make_person(self, rng: np.random.Generator) -> _Person:
        p = self.params
        shirt = _hsv_to_bgr(rng.uniform(0, 360), rng.uniform(0.0, p.shirt_sat_max), rng.uniform(*p.shirt_val_range))
        head = _hsv_to_bgr(rng.uniform(15, 40), rng.uniform(0.05, 0.35), rng.uniform(0.04, p.head_val_max))
        skin = _hsv_to_bgr(rng.uniform(*p.skin_hue_range_deg), rng.uniform(*p.skin_sat_range), rng.uniform(0.45, 0.85))
        style = p.arms if p.arms != "random" else ("skin" if rng.random() < 0.5 else "sleeve")
        arm = skin if style == "skin" else _scaled(shirt, 0.8)
        return _Person(shirt, _scaled(shirt, 0.6), head, skin, arm)

    # ---- per frame --------------------------------------------------------------------------

    def render(self, k: int) -> np.ndarray:
        """(H,W,3) uint8 BGR frame for truth index `k` (0 <= k < n_frames)."""
        t = self.truth
        if not (0 <= k < t.n_frames):
            raise IndexError(f"frame {k} outside 0..{t.n_frames - 1}")
        frame = self._background.copy()
        self._draw_boxes(frame, k)
        self._draw_person(frame, k)
        if self._gain is not None:
            frame = cv2.multiply(frame, self._gain, scale=1.0 / _GAIN_ONE)
        if self._noise_pos is not None:
            oy, ox = self._noise_offsets[k]
            pos = self._noise_pos[oy : oy + self.height, ox : ox + self.width]
            neg = self._noise_neg[oy : oy + self.height, ox : ox + self.width]
            if self._noise_flip[k]:
                pos, neg = neg, pos
            cv2.add(frame, pos, dst=frame)
            cv2.subtract(frame, neg, dst=frame)
        if self.params.jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.params.jpeg_quality])
            if ok:
                frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        return frame

    def _draw_boxes(self, frame: np.ndarray, k: int) -> None:
        t = self.truth
        half = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * 0.5
        for i, box in enumerate(t.boxes):
            c = t.box_xy_m[k, i]
            a = float(t.box_angle_rad[k, i])
            if not (np.all(np.isfinite(c)) and math.isfinite(a)):
                continue
            rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            corners_m = c + (half * box.side_m) @ rot.T  # (4,2) world
            pts = _fixed(self.calibration.world_to_px(corners_m))
            cv2.fillConvexPoly(frame, pts, self._box_bgr[i], lineType=cv2.LINE_AA, shift=_SHIFT)
            if self.params.outline_px > 0:
                cv2.polylines(frame, [pts], True, self._box_outline_bgr[i], self.params.outline_px, cv2.LINE_AA, _SHIFT)

    def _draw_person(self, frame: np.ndarray, k: int) -> None:
        t = self.truth
        pos = np.asarray(t.person_xy_m[k], dtype=float)
        heading = float(t.person_heading_rad[k])
        if not (np.all(np.isfinite(pos)) and math.isfinite(heading)):
            return
        p = self.params
        look = self._person
        to_px = self.calibration.world_to_px
        width_m = p.person_scale * t.arena_radius_m
        depth_m = p.person_depth_ratio * width_m
        fwd = np.array([math.cos(heading), math.sin(heading)])
        lat = np.array([-fwd[1], fwd[0]])
        px_per_m = 1.0 / self.calibration.m_per_px

        # Body: ellipse with semi-axes width/2 across the heading and depth/2 along it.
        th = np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False)
        body_m = pos + np.outer(np.cos(th) * 0.5 * width_m, lat) + np.outer(np.sin(th) * 0.5 * depth_m, fwd)
        body_px = _fixed(to_px(body_m))
        cv2.fillConvexPoly(frame, body_px, look.shirt_bgr, lineType=cv2.LINE_AA, shift=_SHIFT)
        cv2.polylines(frame, [body_px], True, look.outline_bgr, 1, cv2.LINE_AA, _SHIFT)

        shoulders = pos + np.outer([1.0, -1.0], 0.4 * width_m * lat)  # (2,2) left, right
        hands = self._hand_points(k, pos, fwd, lat, shoulders, width_m)
        arm_px = max(1, int(round(0.11 * width_m * px_per_m)))
        hand_r = max(1.0, 0.055 * width_m * px_per_m)
        sh_px, hd_px = _fixed(to_px(shoulders)), _fixed(to_px(hands))
        # Arms over the torso's front (they are above it when reaching forward), under the head.
        for s, e in zip(sh_px, hd_px, strict=True):
            cv2.line(frame, tuple(s), tuple(e), look.arm_bgr, arm_px, cv2.LINE_AA, _SHIFT)
            cv2.circle(frame, tuple(e), int(round(hand_r * _ONE)), look.skin_bgr, -1, cv2.LINE_AA, _SHIFT)

        # Head seen from above: slightly longer front-to-back, a little ahead of the shoulders.
        head_c = pos + 0.06 * width_m * fwd
        head_m = head_c + np.outer(np.cos(th) * 0.19 * width_m, lat) + np.outer(np.sin(th) * 0.23 * width_m, fwd)
        cv2.fillConvexPoly(frame, _fixed(to_px(head_m)), look.head_bgr, lineType=cv2.LINE_AA, shift=_SHIFT)

    def _hand_points(
        self,
        k: int,
        pos: np.ndarray,
        fwd: np.ndarray,
        lat: np.ndarray,
        shoulders: np.ndarray,
        width_m: float,
    ) -> np.ndarray:
        """(2,2) world positions of the hands, metres.

        While pushing they rest on the near face of the target box (`person_target_box` holds a
        box id); otherwise they are held a little in front of the shoulders.
        """
        t = self.truth
        relaxed = shoulders + 0.3 * width_m * fwd - np.outer([1.0, -1.0], 0.05 * width_m * lat)
        if not bool(t.pushing[k]):
            return relaxed
        i = self._box_index.get(int(t.person_target_box[k]))
        if i is None:
            return relaxed
        c = t.box_xy_m[k, i]
        if not np.all(np.isfinite(c)):
            return relaxed
        side = t.boxes[i].side_m
        to_box = c - pos
        dist = float(np.hypot(*to_box))
        u = to_box / dist if dist > 1e-9 else fwd
        v = np.array([-u[1], u[0]])
        near = c - 0.45 * side * u
        hands = near + np.outer([1.0, -1.0], 0.3 * side * v)
        # Arms have a finite reach: if the truth puts the box far away, the hands stop short.
        reach = 0.95 * width_m
        arm = hands - shoulders
        length = np.hypot(arm[:, 0], arm[:, 1])
        scale = np.minimum(1.0, reach / np.maximum(length, 1e-9))
        return shoulders + arm * scale[:, None]


def check_size(size: tuple[int, int]) -> tuple[int, int]:
    ok = (
        isinstance(size, tuple | list)
        and len(size) == 2
        and all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in size)
    )
    if ok:
        w, h = int(size[0]), int(size[1])
        ok = MIN_SIZE[0] <= w <= MAX_SIZE[0] and MIN_SIZE[1] <= h <= MAX_SIZE[1]
    if not ok:
        raise ConfigError(
            f"render.size = {size!r} is not allowed; expected (width, height) integers from "
            f"{MIN_SIZE[0]}x{MIN_SIZE[1]} to {MAX_SIZE[0]}x{MAX_SIZE[1]}"
        )
    if w % 2 or h % 2:
        # OpenCV's writers (mp4v and MJPG alike) drop an odd last column or row: the file would not be
        # the size its truth records.
        raise ConfigError(
            f"render.size = {w}x{h} is not allowed; the video encoders keep even sizes only "
            f"(e.g. {w - w % 2}x{h - h % 2})"
        )
    return w, h


def write_video(
    truth: SceneTruth,
    path: Path,
    *,
    size: tuple[int, int] = (640, 480),
    fps: float = 15.0,
    params: RenderParams | None = None,
    seed: int = 0,
    progress: bool = True,
    label: str | None = None,
) -> VideoInfo:
    """Render every truth frame into a video file, one video frame per truth frame (`label`: the
    progress bar's name, default the file's).

    `.mp4` is written with the mp4v codec, `.avi` with MJPG. `fps` (10-30) is the file's frame
    rate; it is normally the truth's `rate_hz`. Returns the `VideoInfo` to store in the truth
    (file name only). Raises `BoxIntentError` for an unknown suffix or a writer OpenCV cannot open.
    """
    path = Path(path)
    codec = VIDEO_CODECS.get(path.suffix.lower())
    if codec is None:
        raise BoxIntentError(f"{path}: video suffix must be one of {sorted(VIDEO_CODECS)}")
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not (FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise ConfigError(f"render.fps = {fps!r} is not allowed; expected a number in [{FPS_RANGE[0]}, {FPS_RANGE[1]}]")
    renderer = SceneRenderer(truth, size=size, params=params, seed=seed)
    w, h = renderer.width, renderer.height
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), float(fps), (w, h))
    if not writer.isOpened():
        raise BoxIntentError(f"{path}: OpenCV cannot open a {codec} video writer here")
    try:
        frames = tqdm(range(truth.n_frames), desc=label or path.name, unit="frame", file=sys.stderr,
                      disable=not progress)
        for k in frames:
            writer.write(renderer.render(k))
    finally:
        writer.release()
    if not path.is_file() or path.stat().st_size == 0:
        raise BoxIntentError(f"{path}: OpenCV wrote no video data")
    # OpenCV's writer only logs a failed write (a full disk): read the file back to know it is whole.
    check = cv2.VideoCapture(str(path))
    try:
        written = int(check.get(cv2.CAP_PROP_FRAME_COUNT)) if check.isOpened() else 0
    finally:
        check.release()
    if written != truth.n_frames:
        raise BoxIntentError(f"{path}: the video was not written whole ({written} of {truth.n_frames} frames "
                             "readable back; is the disk full?)")
    return VideoInfo(file=path.name, width=w, height=h, fps=float(fps), arena_px=renderer.arena_px)
