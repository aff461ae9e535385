"""Colour-blob box detection: one `Detection` per visible box per frame.

Per frame: crop the arena's bounding square, downscale it so that a box is still about a dozen
pixels wide, convert to HSV once, and for each colour class threshold hue/saturation/value
inside the floor disk, clean the mask with morphology sized from the expected box side, and
label connected components. The person is rejected by colour (the shirt and head are
unsaturated or dark, skin lies outside the box hue ranges) and by size (thin arms vanish in
the opening; scraps smaller than a visible fraction of one box are dropped).

Touching same-colour boxes give one blob; it holds n = round(area / single-box area) boxes
and is split by k-means on its pixel coordinates. Boxes are equal squares, so the k-means
(Voronoi) partition of their union puts a centre on each square, for rows, L shapes and 2x2
blocks alike, where distance-transform peaks would be ambiguous along the flat ridge of a row.
k-means is seeded deterministically (farthest-point from the deepest pixel), so the same frame
always gives the same detections.

The single-box area comes from the box side in metres when given, otherwise it is learned
from the first frames as the median area of blobs that look like one square (filled
rotated rectangle, aspect near 1, size within the prior range of box sides).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import ArenaCalibration, Detection
from pipeline.validation import check_range


@dataclass(frozen=True, slots=True)
class ColorClass:
    """One box colour. Hue ranges are (lo, hi) in degrees 0-360; lo > hi wraps through 0 (red).

    Saturation and value are fractions 0-1 of the HSV cone."""

    name: str
    hue_ranges_deg: tuple[tuple[float, float], ...]
    min_saturation: float = 0.4
    min_value: float = 0.2

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError("detection.colors[].name must be a non-empty string")
        if len(self.hue_ranges_deg) == 0:
            raise ConfigError(f"detection.colors[{self.name}].hue_ranges_deg needs at least one (lo, hi) pair")
        for lo, hi in self.hue_ranges_deg:
            if not (0.0 <= lo <= 360.0 and 0.0 <= hi <= 360.0):
                raise ConfigError(
                    f"detection.colors[{self.name}].hue_ranges_deg = ({lo}, {hi}) must lie in [0, 360] degrees"
                )
        check_range("detection", f"colors[{self.name}].min_saturation", self.min_saturation, 0.0, 1.0)
        check_range("detection", f"colors[{self.name}].min_value", self.min_value, 0.0, 1.0)

    def cv_bounds(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """inRange (lower, upper) bounds for 8-bit OpenCV HSV (H 0-179, S and V 0-255)."""
        s_lo = int(np.ceil(self.min_saturation * 255))
        v_lo = int(np.ceil(self.min_value * 255))
        out = []
        for lo, hi in self.hue_ranges_deg:
            pieces = [(lo, hi)] if lo <= hi else [(lo, 360.0), (0.0, hi)]
            for a, b in pieces:
                h_lo = int(np.ceil(a / 2.0))
                h_hi = min(179, int(np.floor(b / 2.0)))
                if h_lo <= h_hi:
                    out.append((np.array([h_lo, s_lo, v_lo], np.uint8), np.array([h_hi, 255, 255], np.uint8)))
        return out


def default_colors() -> tuple[ColorClass, ...]:
    """Red, green and blue boxes: nominal hue +-10 degrees plus margin for compression and lighting."""
    return (
        ColorClass("red", ((345.0, 15.0),), min_saturation=0.42, min_value=0.2),
        ColorClass("green", ((95.0, 145.0),), min_saturation=0.35, min_value=0.15),
        ColorClass("blue", ((215.0, 265.0),), min_saturation=0.35, min_value=0.15),
    )


# detection.downscale -> OpenCV interpolation for an exact power-of-two reduction. Nearest-exact
# takes source pixel floor((u + 0.5) f) = f u + f // 2 of block u; area averages the f x f block.
DOWNSCALE_METHODS: dict[str, int] = {"sample": cv2.INTER_NEAREST_EXACT, "area": cv2.INTER_AREA}


@dataclass(frozen=True, slots=True)
class DetectionParams:
    """Box detector settings. `_d` = fraction of the arena floor diameter, `_side` = fraction of
    the expected box side, `_area` = fraction of the single-box area."""

    colors: tuple[ColorClass, ...] = field(default_factory=default_colors)
    box_side_min_d: float = 0.05  # prior range of the box side ...
    box_side_max_d: float = 0.09  # ... relative to the floor diameter
    work_box_side_px: float = 10.0  # halve the image while the smallest expected box side stays this wide
    open_side: float = 0.2  # opening kernel (removes speckle and thin arms)
    close_side: float = 0.12  # closing kernel (fills compression holes, bridges a thin outline)
    min_visible_area: float = 0.3  # a blob smaller than this is not a box (or too occluded to place)
    disk_margin_d: float = 0.005  # the floor disk mask reaches this much past the floor edge
    square_min_fill: float = 0.8  # area / min-area-rect area of a blob taken as one square
    square_max_aspect: float = 1.35  # long / short side of that rectangle
    learn_min_samples: int = 3  # square-looking blobs needed before the learned area is used
    learn_max_frames: int = 50  # stop looking for them after this many frames (prior stays in use)
    kmeans_iters: int = 20
    # "area" averages each power-of-two block, "sample" takes its centre pixel: sampling reads
    # half the frame's rows and is faster, averaging halves the pixel noise and places boxes
    # more precisely.
    downscale: str = "area"

    def __post_init__(self) -> None:
        if not 1 <= len(self.colors) <= 8:
            raise ConfigError(f"detection.colors must list 1 to 8 colour classes, got {len(self.colors)}")
        names = [c.name for c in self.colors]
        if len(set(names)) != len(names):
            raise ConfigError(f"detection.colors has duplicate names {names}")
        check_range("detection", "box_side_min_d", self.box_side_min_d, 0.005, 0.5)
        check_range("detection", "box_side_max_d", self.box_side_max_d, self.box_side_min_d, 0.5)
        check_range("detection", "work_box_side_px", self.work_box_side_px, 4.0, 1000.0)
        check_range("detection", "open_side", self.open_side, 0.0, 0.6)
        check_range("detection", "close_side", self.close_side, 0.0, 0.6)
        check_range("detection", "min_visible_area", self.min_visible_area, 0.01, 1.0)
        check_range("detection", "disk_margin_d", self.disk_margin_d, -0.2, 0.2)
        check_range("detection", "square_min_fill", self.square_min_fill, 0.3, 1.0)
        check_range("detection", "square_max_aspect", self.square_max_aspect, 1.0, 3.0)
        check_range("detection", "learn_min_samples", self.learn_min_samples, 1, 1000)
        check_range("detection", "learn_max_frames", self.learn_max_frames, 0, 10**6)
        check_range("detection", "kmeans_iters", self.kmeans_iters, 1, 1000)
        if self.downscale not in DOWNSCALE_METHODS:
            raise ConfigError(f"detection.downscale = {self.downscale!r} must be one of {list(DOWNSCALE_METHODS)}")


@dataclass(frozen=True, slots=True)
class _Blob:
    color: str
    xy_work: tuple[float, float]
    area_work: float


@dataclass(frozen=True, slots=True)
class _Component:
    color: str
    contour: np.ndarray  # (K,1,2) int32 work pixels
    xy_work: tuple[float, float]
    area_work: float  # pixel count


def _component(color: str, contour: np.ndarray) -> _Component:
    """Area and centroid of one outer contour, counted in pixels.

    The polygon through boundary pixel centres misses half a pixel along the perimeter:
    pixels ~= polygon area + perimeter / 2 + 1 (exact for axis-aligned rectangles).
    """
    m = cv2.moments(contour)
    area = m["m00"] + 0.5 * cv2.arcLength(contour, True) + 1.0
    if m["m00"] > 0:
        xy = (m["m10"] / m["m00"], m["m01"] / m["m00"])
    else:
        pts = contour.reshape(-1, 2)
        xy = (float(pts[:, 0].mean()), float(pts[:, 1].mean()))
    return _Component(color, contour, (float(xy[0]), float(xy[1])), float(area))


def _pixels(contour: np.ndarray) -> np.ndarray:
    """(P,2) float (x, y) coordinates of the pixels inside an outer contour."""
    bx, by, bw, bh = cv2.boundingRect(contour)
    canvas = np.zeros((bh, bw), np.uint8)
    cv2.drawContours(canvas, [contour], -1, 1, thickness=-1, offset=(-bx, -by))
    ys, xs = np.nonzero(canvas)
    return np.column_stack((xs + bx, ys + by)).astype(np.float64)


class BoxDetector:
    """Finds boxes in BGR frames of one fixed camera view.

    Learned attributes (work pixels converted to original image pixels):
    `single_box_area_px_` the area of one unoccluded box (None while only the prior is known).
    """

    def __init__(self, params: DetectionParams, arena: ArenaCalibration, *, box_side_m: float | None = None):
        if box_side_m is not None and not box_side_m > 0:
            raise ConfigError(f"box_side_m = {box_side_m!r} must be > 0 metres")
        self.params = params
        self.arena = arena
        self.box_side_m = box_side_m
        diam_px = 2.0 * arena.r_px
        if box_side_m is not None:
            side_px = box_side_m / arena.m_per_px
            # The learning window allows for outlines and blur around the nominal side.
            self._side_range_px = (0.8 * side_px, 1.25 * side_px)
            self._prior_area = side_px * side_px
        else:
            lo, hi = params.box_side_min_d * diam_px, params.box_side_max_d * diam_px
            self._side_range_px = (lo, hi)
            # Geometric mean of the side range: the prior errs by the same factor either way.
            self._prior_area = lo * hi
        self.single_box_area_px_: float | None = None
        self._learn_samples: list[float] = []
        self._frames_seen = 0
        self._geometry_for: tuple[int, int] | None = None

    # --- geometry, fixed per image size ---------------------------------------------------------

    def _setup(self, shape: tuple[int, int]) -> None:
        """Crop window, work scale and floor-disk mask for (H, W) frames."""
        h, w = shape
        a, p = self.arena, self.params
        reach = a.r_px * (1.0 + 2.0 * p.disk_margin_d) + 1.0
        x0, x1 = max(0, int(np.floor(a.cx_px - reach))), min(w, int(np.ceil(a.cx_px + reach)) + 1)
        y0, y1 = max(0, int(np.floor(a.cy_px - reach))), min(h, int(np.ceil(a.cy_px + reach)) + 1)
        if x1 - x0 < 4 or y1 - y0 < 4:
            raise ConfigError(
                f"arena circle ({a.cx_px:.0f}, {a.cy_px:.0f}, r={a.r_px:.0f}) lies outside {w}x{h} frames"
            )
        # A power-of-two reduction (block sampling, or exact 2x2 INTER_AREA steps) is several times
        # faster than an arbitrary-ratio resize and keeps the pixel-centre mapping exact.
        halvings = 0
        while self._side_range_px[0] / 2 ** (halvings + 1) >= p.work_box_side_px:
            halvings += 1
        f = 2**halvings
        x0, x1 = _fit_multiple(x0, x1, f, w)
        y0, y1 = _fit_multiple(y0, y1, f, h)
        self._crop = (x0, x1, y0, y1)
        self._halvings = halvings
        ww, wh = (x1 - x0) // f, (y1 - y0) // f
        self._sx = self._sy = 1.0 / f
        # Work pixel u stands for image pixel x0 + f u + offset: the block's centre (f - 1) / 2
        # when averaged, its sampled pixel f // 2 otherwise.
        self._offset_px = f // 2 if p.downscale == "sample" else (f - 1) / 2.0
        u = f * np.arange(ww) + self._offset_px + x0
        v = f * np.arange(wh) + self._offset_px + y0
        rr = a.r_px * (1.0 + 2.0 * p.disk_margin_d)
        disk = (u[None, :] - a.cx_px) ** 2 + (v[:, None] - a.cy_px) ** 2 <= rr * rr
        self._disk = disk.astype(np.uint8) * 255
        self._luts = _class_luts(p.colors)
        self._geometry_for = shape

    @property
    def work_scale(self) -> tuple[float, float]:
        """(sx, sy) work pixels per image pixel (valid after the first frame)."""
        return self._sx, self._sy

    def _work_area(self, area_px: float) -> float:
        return area_px * self._sx * self._sy

    def _prior_area_px(self) -> float:
        return self._prior_area

    def _kernel(self, frac: float, side_work: float) -> np.ndarray | None:
        # Odd sizes only: an even kernel's anchor is off-centre and would shift every blob.
        k = 2 * int(round(frac * side_work / 2.0)) + 1
        if k < 3:
            return None
        return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))

    # --- per frame -----------------------------------------------------------------------------

    def detect(self, frame_bgr: np.ndarray, *, frame: int, t_ns: int) -> list[Detection]:
        """Boxes in one (H,W,3) uint8 BGR frame; xy_px in image pixels, xy_m via the calibration."""
        if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3:
            raise ConfigError(f"detect expects an (H,W,3) BGR frame, got shape {frame_bgr.shape}")
        if self._geometry_for != frame_bgr.shape[:2]:
            self._setup(frame_bgr.shape[:2])
        p = self.params
        x0, x1, y0, y1 = self._crop
        crop = frame_bgr[y0:y1, x0:x1]
        work = crop
        if self._halvings and p.downscale == "sample":
            f = 2**self._halvings
            work = cv2.resize(crop, (crop.shape[1] // f, crop.shape[0] // f), interpolation=cv2.INTER_NEAREST_EXACT)
        else:
            for _ in range(self._halvings):
                work = cv2.resize(work, (work.shape[1] // 2, work.shape[0] // 2), interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(work, cv2.COLOR_BGR2HSV)

        side_known_px = (
            np.sqrt(self.single_box_area_px_) if self.single_box_area_px_ else np.sqrt(self._prior_area_px())
        )
        side_work = side_known_px * np.sqrt(self._sx * self._sy)
        k_open = self._kernel(p.open_side, side_work)
        k_close = self._kernel(p.close_side, side_work)

        # Every colour class in one pass: bit i of `label` says pixel passes class i's hue range
        # and its saturation and value gates (the union of its inRange boxes), inside the disk.
        h, s, v = cv2.split(hsv)
        lut_h, lut_s, lut_v = self._luts
        label = cv2.bitwise_and(cv2.LUT(h, lut_h), cv2.LUT(s, lut_s))
        label = cv2.bitwise_and(label, cv2.LUT(v, lut_v))
        label = cv2.bitwise_and(label, self._disk)
        if k_open is not None:
            # One opening of the union of all classes: speckle and thin arms go the same way as
            # per class, at a third of the cost (classes hardly ever share a thin structure).
            any_class = cv2.compare(label, 0, cv2.CMP_GT)
            label = cv2.bitwise_and(label, cv2.morphologyEx(any_class, cv2.MORPH_OPEN, k_open))

        components: list[_Component] = []
        for bit, c in enumerate(p.colors):
            name = c.name
            # 0 / (1 << bit): morphology and contours only look at nonzero, so no 0/255 compare.
            mask = cv2.bitwise_and(label, 1 << bit)
            if k_close is not None:
                mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k_close)
            # Outer contours are several times cheaper than labelling every pixel; polygon moments
            # give area and centroid, and the few merged blobs are rasterised again for k-means.
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for c in contours:
                components.append(_component(name, c))

        self._frames_seen += 1
        if self.single_box_area_px_ is None and self._frames_seen <= p.learn_max_frames:
            self._learn(components)

        a1_work = self._work_area(self.single_box_area_px_ or self._prior_area_px())
        blobs: list[_Blob] = []
        for comp in components:
            if comp.area_work < p.min_visible_area * a1_work:
                continue
            n = max(1, int(np.floor(comp.area_work / a1_work + 0.5)))
            if n == 1:
                blobs.append(_Blob(comp.color, comp.xy_work, comp.area_work))
                continue
            centres, counts = _kmeans(_pixels(comp.contour), n, iters=p.kmeans_iters)
            for c, cnt in zip(centres, counts, strict=True):
                blobs.append(_Blob(comp.color, (float(c[0]), float(c[1])), float(cnt)))

        if not blobs:
            return []
        xy_work = np.array([b.xy_work for b in blobs])
        xy_px = np.column_stack(
            (xy_work[:, 0] / self._sx + self._offset_px + x0, xy_work[:, 1] / self._sy + self._offset_px + y0)
        )
        xy_m = self.arena.px_to_world(xy_px)
        inv_area = 1.0 / (self._sx * self._sy)
        return [
            Detection(
                frame=frame,
                t_ns=t_ns,
                color=b.color,
                xy_px=(float(xy_px[k, 0]), float(xy_px[k, 1])),
                xy_m=(float(xy_m[k, 0]), float(xy_m[k, 1])),
                area_px=b.area_work * inv_area,
            )
            for k, b in enumerate(blobs)
        ]

    def _learn(self, components: list[_Component]) -> None:
        """Collect areas of blobs that look like one whole square; fix the median once enough."""
        p = self.params
        lo_side, hi_side = self._side_range_px
        scale_a = self._sx * self._sy
        # Slightly wider than the side prior: outlines and blur shave a box's visible area.
        lo_a, hi_a = 0.6 * lo_side * lo_side * scale_a, 1.15 * hi_side * hi_side * scale_a
        for comp in components:
            if not lo_a <= comp.area_work <= hi_a:
                continue
            (_, _), (rw, rh), _ = cv2.minAreaRect(comp.contour)
            # A rectangle through boundary pixel centres is one pixel short per side.
            rw, rh = rw + 1.0, rh + 1.0
            if comp.area_work / (rw * rh) >= p.square_min_fill and max(rw, rh) / min(rw, rh) <= p.square_max_aspect:
                self._learn_samples.append(comp.area_work / scale_a)
        if len(self._learn_samples) >= p.learn_min_samples:
            self.single_box_area_px_ = float(np.median(self._learn_samples))


def _class_luts(colors: tuple[ColorClass, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(256,) uint8 lookup tables for H, S and V: bit i set where class i's inRange bounds admit
    the channel value. ANDing the three looked-up bytes gives bit i iff some (H, S, V) box of
    class i holds the pixel, because a class's boxes share their S and V bounds."""
    lut_h, lut_s, lut_v = (np.zeros(256, np.uint8) for _ in range(3))
    for i, c in enumerate(colors):
        bit = np.uint8(1 << i)
        for lo, hi in c.cv_bounds():
            lut_h[int(lo[0]) : int(hi[0]) + 1] |= bit
            lut_s[int(lo[1]) : int(hi[1]) + 1] |= bit
            lut_v[int(lo[2]) : int(hi[2]) + 1] |= bit
    return lut_h, lut_s, lut_v


def _fit_multiple(lo: int, hi: int, f: int, limit: int) -> tuple[int, int]:
    """Grow (or, at the image border, shrink) [lo, hi) within [0, limit) to a multiple of f long."""
    extra = (-(hi - lo)) % f
    grow_hi = min(extra, limit - hi)
    hi += grow_hi
    lo -= min(extra - grow_hi, lo)
    short = (hi - lo) % f
    return lo, hi - short


def _kmeans(pts: np.ndarray, k: int, *, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """k-means on (P,2) points -> ((k,2) centres, (k,) member counts), best of three seedings.

    Lloyd's iterations stop in local minima that matter here (a row of four seeded at both ends
    and twice in the middle splits the middle pair across the row), so it starts from three
    deterministic seedings and keeps the lowest within-cluster sum of squares:
    farthest-point sampling (good for blocks and L shapes), quantiles along the principal axis
    (rows), and a rows x cols grid in the blob's minimum-area rectangle (rectangular blocks).

    The iterations run in OpenCV's k-means from the seeds' nearest-centre labels (one attempt,
    so no random centres; an emptied cluster takes the farthest point of the largest), on a
    regular subsample of about `_KMEANS_POINTS_PER_CLUSTER` points per cluster (pixels of a blob
    lie on a grid, so every few rows and columns keep its shape); the iterations on every point
    then start from the best subsample solution and take a few steps only.
    """
    k = min(k, pts.shape[0])
    x, y = pts[:, 0], pts[:, 1]
    stride = max(1, int(np.sqrt(pts.shape[0] / (k * _KMEANS_POINTS_PER_CLUSTER))))
    sub = pts[((x.astype(np.int64) % stride) == 0) & ((y.astype(np.int64) % stride) == 0)] if stride > 1 else pts
    if sub.shape[0] < 2 * k:
        sub = pts
    sub32 = sub.astype(np.float32)
    # Converged when no centre moves by more than a hundredth of a (work) pixel.
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, iters, 0.01)
    best: tuple[float, np.ndarray] | None = None
    for seeds in (_farthest_seeds(sub, k), _axis_seeds(sub, k), _grid_seeds(sub, k)):
        if seeds is None:
            continue
        labels = _nearest(sub, seeds).astype(np.int32).reshape(-1, 1)
        sse, _, centres = cv2.kmeans(sub32, k, labels, criteria, 1, cv2.KMEANS_USE_INITIAL_LABELS)
        if best is None or sse < best[0] * (1.0 - 1e-6):
            best = (float(sse), centres.astype(np.float64))
    if best is None:  # unreachable: farthest-point seeds always exist
        raise ValueError("k-means needs at least one seeding")
    if sub is pts:
        return best[1], np.bincount(_nearest(pts, best[1]), minlength=k)
    # The subsample's optimum is within a fraction of its stride of the full one's: a few
    # iterations on every point from there.
    labels = _nearest(pts, best[1]).astype(np.int32).reshape(-1, 1)
    _, labels, centres = cv2.kmeans(pts.astype(np.float32), k, labels, criteria, 1, cv2.KMEANS_USE_INITIAL_LABELS)
    return centres.astype(np.float64), np.bincount(labels.ravel(), minlength=k)


# Points per cluster kept for the seeded k-means runs: enough to keep a square's shape, few
# enough that three runs cost less than one on every pixel of a large blob.
_KMEANS_POINTS_PER_CLUSTER = 250


def _nearest(pts: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(P,) index of the nearest of (k,2) centres for each of (P,2) points."""
    # Coordinates apart: broadcasting over a trailing axis of length 2 is several times slower.
    d2 = (pts[:, 0, None] - centres[:, 0]) ** 2 + (pts[:, 1, None] - centres[:, 1]) ** 2  # (P, k)
    return d2.argmin(axis=1)


def _farthest_seeds(pts: np.ndarray, k: int) -> np.ndarray:
    """Farthest-point sampling from the point farthest from the centroid -> (k,2)."""
    x, y = pts[:, 0], pts[:, 1]
    idx = [int(np.argmax((x - x.mean()) ** 2 + (y - y.mean()) ** 2))]
    d2 = (x - x[idx[0]]) ** 2 + (y - y[idx[0]]) ** 2
    for _ in range(1, k):
        idx.append(int(np.argmax(d2)))
        d2 = np.minimum(d2, (x - x[idx[-1]]) ** 2 + (y - y[idx[-1]]) ** 2)
    return pts[idx]


def _axis_seeds(pts: np.ndarray, k: int) -> np.ndarray | None:
    """Centres of k equal-count slices along the principal axis -> (k,2)."""
    if k < 2:
        return None
    mean = pts.mean(axis=0)
    dx, dy = pts[:, 0] - mean[0], pts[:, 1] - mean[1]
    # Principal axis of the 2x2 covariance: angle = atan2(2 sxy, sxx - syy) / 2.
    a = 0.5 * np.arctan2(2.0 * float(dx @ dy), float(dx @ dx) - float(dy @ dy))
    axis = np.array([np.cos(a), np.sin(a)])
    t = np.sort(dx * axis[0] + dy * axis[1])
    q = t[np.minimum(((np.arange(k) + 0.5) / k * t.shape[0]).astype(np.int64), t.shape[0] - 1)]
    return mean + q[:, None] * axis[None, :]


def _grid_seeds(pts: np.ndarray, k: int) -> np.ndarray | None:
    """Cell centres of the rows x cols grid (rows * cols == k, closest to the blob's aspect) laid
    over its minimum-area rectangle -> (k,2); None when k has no factorisation with rows > 1."""
    pairs = [(a, k // a) for a in range(2, int(np.sqrt(k)) + 1) if k % a == 0]
    if not pairs:
        return None
    (cx, cy), (w, h), ang = cv2.minAreaRect(pts.astype(np.float32))
    long_, short = max(w, h), max(min(w, h), 1e-6)
    rows, cols = min(pairs, key=lambda p: abs(np.log((p[1] / p[0]) / (long_ / short))))
    u = (np.arange(cols) + 0.5) / cols - 0.5
    v = (np.arange(rows) + 0.5) / rows - 0.5
    gu, gv = np.meshgrid(u * long_, v * short)
    a = np.radians(ang) if w >= h else np.radians(ang + 90.0)
    axis_u = np.array([np.cos(a), np.sin(a)])
    axis_v = np.array([-np.sin(a), np.cos(a)])
    return np.array([cx, cy]) + gu.reshape(-1, 1) * axis_u + gv.reshape(-1, 1) * axis_v
