"""Colour-blob box detection: one `Detection` per visible box per frame.

Per frame: crop the arena's bounding square, downscale it so that a box is still about six
pixels wide (the find scale), white-balance it when the floor measured in the first frame is
neither grey nor beige (tracking/white_balance.py: a tinted light would push the floor toward a
class and the boxes out of theirs), convert to HSV once, and for each colour class threshold
hue/saturation/value inside the floor disk, clean the mask with morphology sized from the
expected box side, and take outer contours. The person is rejected by colour (the shirt and
head are unsaturated or dark, skin lies outside the box hue ranges) and by size (thin arms
vanish in the opening; scraps smaller than a visible fraction of one box are dropped).

Each blob is then measured on the work scale (a box about a dozen pixels wide, or the image
itself for small boxes): the pixels of its class inside its own window, within a ring of a few
find pixels around its contour (edge blocks mixed with the floor, corners the opening shaved).
The frame-wide passes run on four times fewer pixels than on the work scale, and positions
keep the work scale's precision; finding blobs on the coarse scale alone would double the
position error. Small videos are not reduced at all.

Touching same-colour boxes give one blob; it holds n = round(area / single-box area) boxes
and is split by k-means on its pixel coordinates. Boxes are equal squares, so the k-means
(Voronoi) partition of their union puts a centre on each square, for rows, L shapes and 2x2
blocks alike, where distance-transform peaks would be ambiguous along the flat ridge of a row.
k-means is seeded deterministically (farthest-point from the deepest pixel), so the same frame
always gives the same detections. Priors from the video come on top, each with its key:
the split starts from the previous frame's centres inside the blob when there are as many
(`warm_split_sse_tol`); a split in which a box shows less than a partial view's share of pixels
(the person hides part of it) is replaced by one assignment step from the centres of the blob's
latest whole split, so the box partly hidden gets the centroid of what shows of it and its
neighbours keep theirs, where k-means would move the boundaries into them (`whole_split_sse_tol`);
when the blob never showed whole (a box pushed into a group with the person behind it), boxes seen
whole on their own lately keep their pixels in it when nearly all of them are there, and the
others share the rest (same key); a box partly hidden in such a split, or in the assignment step,
is a partial view (`Detection.partial`) of its cell's pixels (both for boxes of 10 work pixels a
side and more); and once the tracker has learned the boxes
per colour (`box_counts`, set by the pipeline) a blob is split into no more boxes than its colour
has left, unless it exceeds that by a box's worth (`cap_split_at_counts`).

The single-box area comes from the box side in metres when given, otherwise it is learned
from the first frames as the median area of blobs that look like one square (filled
rotated rectangle, aspect near 1, size within the prior range of box sides).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import ArenaCalibration, Detection, PartialView
from pipeline.validation import check_range
from tracking.arena import is_blank_frame
from tracking.white_balance import MIN_FLOOR_LEVEL, balance, floor_gains, floor_median_bgr

# The learning window's areas, relative to the side prior's squares: slightly wider than the
# prior, as outlines and blur shave a box's visible area.
LEARN_AREA_LO = 0.6
LEARN_AREA_HI = 1.15
# The floor's colour is sampled inside this fraction of its radius.
FLOOR_SAMPLE_R = 0.9
# Frames a detector waits for a lit floor (a video may fade in) before it gives up balancing.
BALANCE_MAX_FRAMES = 50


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
            raise ConfigError("detection.colors: every colour class needs a non-empty name")
        if len(self.hue_ranges_deg) == 0:
            raise ConfigError(f"detection.colors[{self.name}].hue_ranges_deg needs at least one (lo, hi) pair")
        for lo, hi in self.hue_ranges_deg:
            if not (0.0 <= lo <= 360.0 and 0.0 <= hi <= 360.0):
                raise ConfigError(
                    f"detection.colors[{self.name}].hue_ranges_deg = ({lo}, {hi}) must lie in [0, 360] degrees"
                )
            # A range of no width, or one between two of OpenCV's 2-degree hue steps, matches no pixel:
            # the colour would silently never be detected.
            if _hue_width_deg(lo, hi) == 0.0 or not _hue_bounds(lo, hi):
                raise ConfigError(
                    f"detection.colors[{self.name}].hue_ranges_deg = ({lo}, {hi}) holds no hue: give lo and hi "
                    "at least 2 degrees apart (lo > hi wraps through 0)"
                )
        check_range("detection", f"colors[{self.name}].min_saturation", self.min_saturation, 0.0, 1.0)
        check_range("detection", f"colors[{self.name}].min_value", self.min_value, 0.0, 1.0)

    def cv_bounds(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """inRange (lower, upper) bounds for 8-bit OpenCV HSV (H 0-179, S and V 0-255)."""
        s_lo = int(np.ceil(self.min_saturation * 255))
        v_lo = int(np.ceil(self.min_value * 255))
        return [
            (np.array([h_lo, s_lo, v_lo], np.uint8), np.array([h_hi, 255, 255], np.uint8))
            for lo, hi in self.hue_ranges_deg
            for h_lo, h_hi in _hue_bounds(lo, hi)
        ]


def _hue_width_deg(lo: float, hi: float) -> float:
    """Degrees of hue from lo to hi, wrapping through 0 when lo > hi ((360, 0) is empty)."""
    return hi - lo if lo <= hi else hi + 360.0 - lo


def _hue_bounds(lo: float, hi: float) -> list[tuple[int, int]]:
    """The (lo, hi) hue range in degrees as inclusive 8-bit OpenCV hue bounds (H 0-179, 2 degrees a
    step), one pair per piece of the range that holds a step; empty when none does."""
    pieces = [(lo, hi)] if lo <= hi else [(lo, 360.0), (0.0, hi)]
    out = []
    for a, b in pieces:
        h_lo = int(np.ceil(a / 2.0))
        h_hi = min(179, int(np.floor(b / 2.0)))
        if h_lo <= h_hi:
            out.append((h_lo, h_hi))
    return out


def default_colors() -> tuple[ColorClass, ...]:
    """Red, green and blue boxes: nominal hue +-10 degrees plus margin for compression and lighting.

    Red's margin is the narrowest: warm surroundings (skin, a beige floor, a wall under warm light)
    lie just above it, and where they meet a red box the pixels blend the two. Compression pulls the
    hue of small boxes toward their surround's, so a small dull red drawn at +10 degrees on a beige
    floor loses pixels past 15, or all of them; a range to 18 recovered those boxes but moved the
    ends of pushes beside warm neighbours (README: "The colour gates at the hue edge")."""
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
    box_side_max_d: float = 0.09  # ... relative to the floor diameter (`process` measures boxes outside it)
    work_box_side_px: float = 10.0  # boxes are measured on the image halved while their smallest side stays this wide
    find_box_side_px: float = 6.0  # blobs are found on the image halved further while that side stays this wide
    open_side: float = 0.2  # opening kernel (removes speckle and thin arms)
    close_side: float = 0.12  # closing kernel (fills compression holes, bridges a thin outline)
    min_visible_area: float = 0.3  # a blob smaller than this is not a box (or too occluded to place)
    disk_margin_d: float = 0.005  # the floor disk mask reaches this much past the floor edge
    square_min_fill: float = 0.8  # area / min-area-rect area of a blob taken as one square
    square_max_aspect: float = 1.35  # long / short side of that rectangle
    learn_min_samples: int = 3  # square-looking blobs needed before the learned area is used
    learn_max_frames: int = 50  # stop looking for them after this many frames (prior stays in use)
    kmeans_iters: int = 20  # k-means iterations when a merged blob is split into boxes
    # A merged blob's split starts from the previous frame's split centres inside it when there
    # are as many: where the boxes were, a frame ago. Its cold seedings spread the centres evenly
    # over what is visible, so a box of the group partly hidden by the person pushes every centre
    # away from the hidden part, by up to a third of a side; the warm start lets the other boxes'
    # centres stay put. The warm split is kept unless its within-cluster sum of squares exceeds
    # the best cold split's by more than this fraction (a stale start after the blob changed).
    warm_split_sse_tol: float = 0.15  # negative: never start from the previous frame
    # Boxes neither appear nor vanish: once the tracker knows how many boxes each colour has, a
    # merged blob is split into no more than that, less one for each other blob of its colour (a
    # row of small boxes measures more than its count of single-box areas: most likely a lone box
    # loses its anti-aliased fringe on four sides, a row only along its outline). A blob a box's
    # worth (0.75 single-box areas) or more above that holds a box the count missed: not capped.
    cap_split_at_counts: bool = True  # split merged blobs into no more boxes than the tracker counts
    # A lone blob smaller than one box is a box partly hidden (by the person, mostly): its centroid
    # lies off the box's centre, toward the part in view, by up to half a side. Such a detection
    # carries the blob's convex hull (`Detection.partial`), from which the tracker finds where a
    # square of the box's side holding it can be (`tracking.partial_view`).
    partial_below_area: float = 0.9  # blobs below this fraction of one box's area are partial views; 0: none
    # k-means moves the centre of a merged blob's box that the person partly hides by more than the
    # centroid of its visible part moves: the boundary with its neighbour shifts into the neighbour
    # (the clusters share the loss), and the warm start carries that drift on frame after frame. A
    # split in which some box gets less than `partial_below_area` of one box's pixels (a partial
    # view's share) is therefore taken, when the blob holds as many centres of a split of that colour
    # in which every box showed whole, as one assignment step from those centres: a box still whole
    # keeps its centre, a partly hidden one gets the centroid of what shows of it in its own cell.
    # Kept unless its within-cluster sum of squares exceeds the k-means split's by more than this
    # fraction (a box moved since).
    whole_split_sse_tol: float = 0.15  # negative: a partly hidden merged blob is split by k-means alone
    # "area" averages each power-of-two block, "sample" takes its centre pixel: sampling reads
    # a fraction of the frame's rows and is faster, averaging halves the pixel noise and places
    # boxes more precisely.
    downscale: str = "area"  # how frames are reduced: "area" (block mean) or "sample" (centre pixel)
    # The classes are set for white light: a tinted light is measured on the floor (grey or beige)
    # in the first frame lit enough and divided out (tracking/white_balance.py).
    white_balance: bool = True  # balance the colours so that the floor reads as lit by white light
    floor_hue_deg: float = 35.0  # floors taken as white-lit: grey to a beige of this hue ...
    floor_max_saturation: float = 0.3  # ... and saturation up to this (HSV)
    max_balance_gain: float = 1.5  # each channel's gain within [1 / this, this]

    def __post_init__(self) -> None:
        if not 1 <= len(self.colors) <= 8:
            raise ConfigError(f"detection.colors must list 1 to 8 colour classes, got {len(self.colors)}")
        names = [c.name for c in self.colors]
        if len(set(names)) != len(names):
            raise ConfigError(f"detection.colors has duplicate names {names}")
        check_range("detection", "box_side_min_d", self.box_side_min_d, 0.005, 0.5)
        check_range("detection", "box_side_max_d", self.box_side_max_d, self.box_side_min_d, 0.5)
        check_range("detection", "work_box_side_px", self.work_box_side_px, 4.0, 1000.0)
        check_range("detection", "find_box_side_px", self.find_box_side_px, 4.0, self.work_box_side_px)
        check_range("detection", "open_side", self.open_side, 0.0, 0.6)
        check_range("detection", "close_side", self.close_side, 0.0, 0.6)
        check_range("detection", "min_visible_area", self.min_visible_area, 0.01, 1.0)
        check_range("detection", "disk_margin_d", self.disk_margin_d, -0.2, 0.2)
        check_range("detection", "square_min_fill", self.square_min_fill, 0.3, 1.0)
        check_range("detection", "square_max_aspect", self.square_max_aspect, 1.0, 3.0)
        check_range("detection", "learn_min_samples", self.learn_min_samples, 1, 1000)
        check_range("detection", "learn_max_frames", self.learn_max_frames, 0, 10**6)
        check_range("detection", "kmeans_iters", self.kmeans_iters, 1, 1000)
        check_range("detection", "warm_split_sse_tol", self.warm_split_sse_tol, -1.0, 10.0)
        check_range("detection", "whole_split_sse_tol", self.whole_split_sse_tol, -1.0, 10.0)
        check_range("detection", "partial_below_area", self.partial_below_area, 0.0, 1.0)
        check_range("detection", "max_balance_gain", self.max_balance_gain, 1.0, 4.0)
        check_range("detection", "floor_hue_deg", self.floor_hue_deg, 0.0, 360.0)
        check_range("detection", "floor_max_saturation", self.floor_max_saturation, 0.0, 1.0)
        if self.downscale not in DOWNSCALE_METHODS:
            raise ConfigError(f"detection.downscale = {self.downscale!r} must be one of {list(DOWNSCALE_METHODS)}")


@dataclass(frozen=True, slots=True)
class _Blob:
    """One connected colour region in work pixels (the measuring scale, crop coordinates).

    Its pixel set is either the inside of `contour` ((K,1,2) int32), or the nonzero pixels of
    `member` ((h,w) uint8) whose pixel (0, 0) is work pixel `origin`."""

    color: str
    xy_work: tuple[float, float]
    area_work: float  # pixel count
    contour: np.ndarray | None = None
    member: np.ndarray | None = None
    origin: tuple[int, int] = (0, 0)

    def pixels(self) -> np.ndarray:
        """(P,2) float (x, y) work coordinates of the blob's pixels."""
        return self.pixel_set().pts

    def pixel_set(self) -> _PixelSet:
        """The blob's pixels with their mask."""
        if self.member is not None:
            return _PixelSet.of_mask(self.member, self.origin)
        assert self.contour is not None
        bx, by, bw, bh = cv2.boundingRect(self.contour)
        canvas = np.zeros((bh, bw), np.uint8)
        cv2.drawContours(canvas, [self.contour], -1, 1, thickness=-1, offset=(-bx, -by))
        return _PixelSet.of_mask(canvas, (bx, by))

    def outlines(self) -> list[np.ndarray]:
        """(K,1,2) int32 outer contours of the blob: its `contour` in work pixels, or each piece of its
        member mask relative to `origin`."""
        if self.contour is not None:
            return [self.contour]
        assert self.member is not None
        contours, _ = cv2.findContours(self.member, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        return list(contours)


def _contour_blob(color: str, contour: np.ndarray) -> _Blob:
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
    return _Blob(color, (float(xy[0]), float(xy[1])), float(area), contour=contour)


class BoxDetector:
    """Finds boxes in BGR frames of one fixed camera view.

    Blobs are found on the crop reduced by a power of two f (`find_box_side_px`) and measured
    on the crop reduced by g <= f (`work_box_side_px`): each blob found is measured again from
    the work pixels of its own window only, so the frame-wide passes run on f^2 / g^2 times
    fewer pixels while the positions keep the precision of the finer scale.

    Learned attributes (work pixels converted to original image pixels):
    `single_box_area_px_` the area of one unoccluded box (None while only the prior is known);
    `lead_in_frames_` the uniform frames (a black or grey lead-in, `is_blank_frame`) that came before
    the first frame showing a scene: they hold no boxes and none of the learning above counts them;
    `floor_bgr_` the floor's median colour in the first frame lit enough (None with balance off or
    before such a frame) and `balance_gains_` the (B, G, R) gains applied to every frame since
    (None also when that colour is neutral).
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
        self.lead_in_frames_ = 0
        self._scene_seen = False
        # Centres (work pixels) of the last frame's split blobs per colour, and that frame's index.
        self._split_centres: dict[str, list[tuple[float, float]]] = {}
        self._split_frame: int | None = None
        # Per colour, the centres (x, y in work pixels) of the latest splits in which every box showed
        # whole, each with the last frame it lay near a merged blob.
        self._whole_centres: dict[str, list[tuple[float, float, int]]] = {}
        # Per colour, boxes lately seen whole on their own, with their pixels (`_KnownBox`).
        self._known: dict[str, list[_KnownBox]] = {}
        # Boxes per colour, once the tracker has learned them (set by the pipeline); None: unknown.
        self.box_counts: dict[str, int] | None = None
        self.floor_bgr_: tuple[float, float, float] | None = None
        self.balance_gains_: tuple[float, float, float] | None = None
        self._gains: np.ndarray | None = None
        self._geometry_for: tuple[int, int] | None = None
        # Structuring elements by size: ellipses under key k, squares under -k.
        self._kernels: dict[int, np.ndarray] = {}

    # --- geometry, fixed per image size ---------------------------------------------------------

    def _halvings(self, min_side_px: float) -> int:
        """Halvings of the image that keep the smallest expected box side >= `min_side_px`."""
        n = 0
        while self._side_range_px[0] / 2 ** (n + 1) >= min_side_px:
            n += 1
        return n

    def _setup(self, shape: tuple[int, int]) -> None:
        """Crop window, the two scales and the floor-disk mask for (H, W) frames."""
        h, w = shape
        a, p = self.arena, self.params
        reach = a.r_px * (1.0 + 2.0 * p.disk_margin_d) + 1.0
        x0, x1 = max(0, int(np.floor(a.cx_px - reach))), min(w, int(np.ceil(a.cx_px + reach)) + 1)
        y0, y1 = max(0, int(np.floor(a.cy_px - reach))), min(h, int(np.ceil(a.cy_px + reach)) + 1)
        if x1 - x0 < 4 or y1 - y0 < 4:
            raise ConfigError(
                f"arena circle ({a.cx_px:.0f}, {a.cy_px:.0f}, r={a.r_px:.0f}) lies outside {w}x{h} frames"
            )
        # Power-of-two reductions (block sampling, or exact 2x2 INTER_AREA steps) are several times
        # faster than arbitrary-ratio resizes and keep the pixel-centre mapping exact; the crop
        # is a whole number of find blocks, each a whole number of work blocks.
        # Never more halvings than the crop has rows or columns: a crop reduced to nothing has no
        # blob to find (boxes as large as the crop, or an arena mostly outside the frame).
        most = int(math.log2(min(x1 - x0, y1 - y0)))
        g = 2 ** min(self._halvings(p.work_box_side_px), most)
        f = max(g, 2 ** min(self._halvings(p.find_box_side_px), most))
        x0, x1 = _fit_multiple(x0, x1, f, w)
        y0, y1 = _fit_multiple(y0, y1, f, h)
        self._crop = (x0, x1, y0, y1)
        self._work_block, self._find_block = g, f
        self._sx = self._sy = 1.0 / g
        # Work pixel u stands for image pixel x0 + g u + offset: the block's centre (g - 1) / 2
        # when averaged, its sampled pixel g // 2 otherwise.
        self._offset_px = g // 2 if p.downscale == "sample" else (g - 1) / 2.0
        ww, wh = (x1 - x0) // f, (y1 - y0) // f
        find_offset = f // 2 if p.downscale == "sample" else (f - 1) / 2.0
        u = f * np.arange(ww) + find_offset + x0
        v = f * np.arange(wh) + find_offset + y0
        rr = a.r_px * (1.0 + 2.0 * p.disk_margin_d)
        disk = (u[None, :] - a.cx_px) ** 2 + (v[:, None] - a.cy_px) ** 2 <= rr * rr
        self._disk = disk.astype(np.uint8) * 255
        # The floor's colour is read well inside its edge, away from the wall's blurred rim.
        inner = (u[None, :] - a.cx_px) ** 2 + (v[:, None] - a.cy_px) ** 2 <= (FLOOR_SAMPLE_R * a.r_px) ** 2
        self._floor_sample = inner.astype(np.uint8)
        self._luts = _class_luts(p.colors)
        self._bounds = [c.cv_bounds() for c in p.colors]
        self._geometry_for = shape

    @property
    def work_scale(self) -> tuple[float, float]:
        """(sx, sy) work pixels per image pixel (valid after the first frame)."""
        return self._sx, self._sy

    @property
    def find_scale(self) -> float:
        """Find pixels per image pixel, <= the work scale (valid after the first frame)."""
        return 1.0 / self._find_block

    def _kernel(self, frac: float, side: float) -> np.ndarray | None:
        # Odd sizes only: an even kernel's anchor is off-centre and would shift every blob.
        k = 2 * int(round(frac * side / 2.0)) + 1
        if k < 3:
            return None
        if k not in self._kernels:
            self._kernels[k] = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        return self._kernels[k]

    def _square(self, k: int) -> np.ndarray:
        if -k not in self._kernels:
            self._kernels[-k] = np.ones((k, k), np.uint8)
        return self._kernels[-k]

    def _reduce(self, image: np.ndarray, f: int, *, exact: bool) -> np.ndarray:
        """(H,W,3) image with H and W multiples of f -> (H/f, W/f, 3).

        `exact` keeps the `downscale` method's meaning at every f; otherwise an averaged
        reduction beyond 2x averages only the block's central 2x2 (a bilinear sample at the
        block centre), which reads half the rows and is enough to find blobs. One pixel per
        block (4-5 times cheaper) loses the thin strips an arm leaves of a box it crosses."""
        if f == 1:
            return image
        size = (image.shape[1] // f, image.shape[0] // f)
        if self.params.downscale == "sample":
            return cv2.resize(image, size, interpolation=cv2.INTER_NEAREST_EXACT)
        if not exact or f == 2:
            # Bilinear at source (u + 0.5) f - 0.5 = f u + (f - 1) / 2 weighs pixels f u + f/2 - 1
            # and f u + f/2 by one half each: the exact block mean for f = 2.
            return cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
        while f > 1:
            image = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
            f //= 2
        return image

    def _label(self, hsv: np.ndarray) -> np.ndarray:
        """(H,W,3) uint8 OpenCV HSV -> (H,W) uint8 whose bit i says the pixel is of class i."""
        h, s, v = cv2.split(hsv)
        lut_h, lut_s, lut_v = self._luts
        label = cv2.bitwise_and(cv2.LUT(h, lut_h), cv2.LUT(s, lut_s))
        return cv2.bitwise_and(label, cv2.LUT(v, lut_v))

    # --- per frame -----------------------------------------------------------------------------

    def detect(self, frame_bgr: np.ndarray, *, frame: int, t_ns: int) -> list[Detection]:
        """Boxes in one (H,W,3) uint8 BGR frame; xy_px in image pixels, xy_m via the calibration."""
        p = self.params
        if self._in_lead_in(frame_bgr):
            self.lead_in_frames_ += 1
            return []
        blobs, x0, y0 = self._blobs(frame_bgr)
        self._frames_seen += 1
        if self.single_box_area_px_ is None and self._frames_seen <= p.learn_max_frames:
            self._learn(blobs)
        return self._boxes(blobs, x0, y0, frame=frame, t_ns=t_ns)

    def blob_census(self, frame_bgr: np.ndarray) -> list[tuple[str, float, bool]]:
        """The colour blobs of one frame before any split: (colour, area in image pixels, whether it
        looks like one square) each. What a side must explain before it sizes a detector. Learns no
        box side; the floor's balance it learns as `detect` would, so that its blobs are `detect`'s. A
        frame of the lead-in (see `lead_in_frames_`) has none."""
        if self._in_lead_in(frame_bgr):
            return []
        blobs, _, _ = self._blobs(frame_bgr)
        inv = 1.0 / (self._sx * self._sy)
        return [(b.color, b.area_work * inv, self._looks_square(b)) for b in blobs]

    @property
    def scene_started(self) -> bool:
        """Whether a frame showing a scene has been detected, measured or censused."""
        return self._scene_seen

    def _in_lead_in(self, frame_bgr: np.ndarray) -> bool:
        # Only until the first frame with a scene: later a uniform frame (a dropout) is detected as
        # any other, with no boxes, and the tracker coasts through it.
        if not self._scene_seen:
            self._arena_crop(frame_bgr)  # the frame's shape checked and the geometry set up, as for any frame
            self._scene_seen = not is_blank_frame(frame_bgr)
        return not self._scene_seen

    def _blobs(self, frame_bgr: np.ndarray) -> tuple[list[_Blob], int, int]:
        """The frame's colour blobs in work pixels, and the crop's origin (x0, y0) in the image."""
        p = self.params
        crop = self._arena_crop(frame_bgr)
        x0, y0 = self._crop[0], self._crop[2]
        g, f = self._work_block, self._find_block
        small = self._reduce(crop, f, exact=f == g)
        if p.white_balance and self.floor_bgr_ is None and self._frames_seen < BALANCE_MAX_FRAMES:
            self._learn_balance(small)
        if self._gains is not None:
            small = balance(small, self._gains)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)

        a1_px = self.single_box_area_px_ or self._prior_area
        side_find = np.sqrt(a1_px) / f
        k_open = self._kernel(p.open_side, side_find)
        k_close = self._kernel(p.close_side, side_find)

        # Every colour class in one pass: bit i of `label` says pixel passes class i's hue range
        # and its saturation and value gates (the union of its inRange boxes), inside the disk.
        label = cv2.bitwise_and(self._label(hsv), self._disk)
        if k_open is not None:
            # One opening of the union of all classes: speckle and thin arms go the same way as
            # per class, at a third of the cost (classes hardly ever share a thin structure).
            any_class = cv2.compare(label, 0, cv2.CMP_GT)
            label = cv2.bitwise_and(label, cv2.morphologyEx(any_class, cv2.MORPH_OPEN, k_open))
        # A box's edge pixels may lie in find pixels that fell below the colour gates (mixed with
        # the floor) or that the opening shaved off: a blob's window and the pixels it claims
        # reach this many find pixels past its outline.
        grow = 1 + (0 if k_open is None else k_open.shape[0] // 2)
        # Edge blocks of a reduced blob count partly, hence the margin before it is measured.
        min_find_area = p.min_visible_area * a1_px / (f * f) * (1.0 if f == g else 0.5)

        blobs: list[_Blob] = []
        found: list[tuple[int, np.ndarray, tuple[int, int, int, int]]] = []  # (class, contour, bbox)
        for ci, c in enumerate(p.colors):
            # 0 / (1 << bit): morphology and contours only look at nonzero, so no 0/255 compare.
            mask = cv2.bitwise_and(label, 1 << ci)
            if k_close is not None:
                mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k_close)
            # Outer contours are several times cheaper than labelling every pixel; polygon moments
            # give area and centroid, and the few merged blobs are rasterised again for k-means.
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for contour in contours:
                if f == g:
                    blob = _contour_blob(c.name, contour)
                    if blob.area_work >= min_find_area:
                        blobs.append(blob)
                    continue
                # The bounding box holds the blob: a cheap upper bound on its area.
                bbox = cv2.boundingRect(contour)
                if bbox[2] * bbox[3] >= min_find_area:
                    found.append((ci, contour, bbox))
        if found:
            blobs.extend(self._measure(crop, found, grow))
        return blobs, x0, y0

    def _boxes(self, blobs: list[_Blob], x0: int, y0: int, *, frame: int, t_ns: int) -> list[Detection]:
        """One detection per box: blobs too small dropped, merged ones split by k-means."""
        p = self.params
        a1_work = self.single_box_area_px_ or self._prior_area
        a1_work *= self._sx * self._sy
        # (colour, x, y, pixel count, visible hull or None) in work pixels
        boxes: list[tuple[str, float, float, float, np.ndarray | None]] = []
        warm_from = self._split_centres if p.warm_split_sse_tol >= 0 and self._split_frame == frame - 1 else {}
        split_centres: dict[str, list[tuple[float, float]]] = {}
        lone_whole: dict[str, list[_Blob]] = {}
        large = a1_work >= _CELL_MIN_SIDE_PX * _CELL_MIN_SIDE_PX  # boxes large enough for their cells to say more
        kept = [b for b in blobs if b.area_work >= p.min_visible_area * a1_work]
        blobs_of = Counter(b.color for b in kept)
        counts = self.box_counts if p.cap_split_at_counts else None
        for b in kept:
            n = max(1, int(np.floor(b.area_work / a1_work + 0.5)))
            if counts is not None and b.color in counts:
                # No more boxes than the colour has, less one for each of its other blobs, unless the
                # blob holds a box's worth more (a count learned short: the extra box must show).
                room = counts[b.color] - (blobs_of[b.color] - 1)
                if 1 <= room < n and b.area_work / a1_work - room < _CAP_EXCESS_MAX:
                    n = room
            if n == 2 and (rect := self._square_area(b)) is not None and rect < _ONE_SQUARE_MAX_AREAS * a1_work:
                # Two equal squares that touch never fill a square outline (a 2:1 rectangle, or 2/3
                # of one at most), and a square of this size holds no 2x2 block: one box larger than
                # the single-box area says (learned on boxes the colour gates shave, while the
                # light's gradient leaves this one whole).
                n = 1
            if n == 1:
                hull = _visible_hull(b) if b.area_work < p.partial_below_area * a1_work else None
                boxes.append((b.color, *b.xy_work, b.area_work, hull))
                if hull is None and b.area_work * p.partial_below_area <= a1_work:
                    # Whole, and not larger than a box by more than a partial view is smaller (a lone
                    # blob that rounds to one box may be a box and part of another).
                    lone_whole.setdefault(b.color, []).append(b)
                continue
            pix = b.pixel_set()
            pts = pix.pts
            warm = _centres_inside(pix, warm_from.get(b.color, ()))
            centres, pixel_counts, sse = _kmeans_sse(
                pts, n, iters=p.kmeans_iters, warm=warm, warm_tol=p.warm_split_sse_tol
            )
            cells = None
            if p.whole_split_sse_tol >= 0:
                centres, pixel_counts, cells = self._split_under_cover(
                    b.color, pix, centres, pixel_counts, a1_work, frame, sse
                )
                if not large:
                    cells = None
                elif cells is None and pixel_counts.min() < p.partial_below_area * a1_work:
                    known = self._split_with_known(b.color, pix, n, a1_work, frame)
                    if known is not None:
                        centres, pixel_counts, cells = known
            for k, (cxy, cnt) in enumerate(zip(centres, pixel_counts, strict=True)):
                # A box partly hidden in a merged blob is a partial view like a lone one, when its
                # cell is its own (drawn from centres of boxes seen whole): what shows of it is the
                # cell's pixels, and the square holding them says where its centre can be.
                hull = None
                if cells is not None and cnt < p.partial_below_area * a1_work:
                    hull = _points_hull(pts[cells == k])
                boxes.append((b.color, float(cxy[0]), float(cxy[1]), float(cnt), hull))
                split_centres.setdefault(b.color, []).append((float(cxy[0]), float(cxy[1])))
        self._split_centres, self._split_frame = split_centres, frame
        if p.whole_split_sse_tol >= 0 and large:
            self._remember_lone(lone_whole, a1_work, frame)

        if not boxes:
            return []
        xy_work = np.array([(bx, by) for _, bx, by, _, _ in boxes], dtype=np.float64)
        xy_px = self._work_to_px(xy_work, x0, y0)
        xy_m = self.arena.px_to_world(xy_px)
        inv_area = 1.0 / (self._sx * self._sy)
        extent_m = (float(np.sqrt(a1_work)) + _PARTIAL_EXTENT_SLACK_PX) * self.arena.m_per_px / self._sx
        return [
            Detection(
                frame=frame,
                t_ns=t_ns,
                color=color,
                xy_px=(float(xy_px[k, 0]), float(xy_px[k, 1])),
                xy_m=(float(xy_m[k, 0]), float(xy_m[k, 1])),
                area_px=area * inv_area,
                partial=None if hull is None else PartialView(self._world_hull(hull, x0, y0), extent_m),
            )
            for k, (color, _, _, area, hull) in enumerate(boxes)
        ]

    def _split_under_cover(
        self, color: str, pix: _PixelSet, centres: np.ndarray, pixel_counts: np.ndarray, a1_work: float, frame: int,
        centres_sse: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """A merged blob's k-means split ((k,2) centres, (k,) pixel counts of its pixels `pix`, and its
        sum of squares if known) ->
        the split to report: that one, or one assignment step from the whole split's centres on the
        blob (`DetectionParams.whole_split_sse_tol`), with then (P,) each pixel's cell (None for
        k-means' own split). Keeps the whole splits' centres up to date."""
        p = self.params
        whole_px = p.partial_below_area * a1_work  # a box with fewer pixels is partly hidden
        # Centres that have lain near no merged blob for a while (their boxes went apart, or stay hidden) go.
        known = [c for c in self._whole_centres.get(color, []) if frame - c[2] <= _WHOLE_CENTRE_MAX_FRAMES]
        if not known and pixel_counts.min() < whole_px:
            return centres, pixel_counts, None
        xy = np.array([c[:2] for c in known], dtype=np.float64).reshape(-1, 2)
        # Held centres on the blob, and near it: the centre of a box mostly hidden lies off what shows.
        reach = 0.5 * math.sqrt(a1_work) + 1.5
        d2 = pix.min_d2(xy, reach)
        pts = pix.pts
        on = d2 <= _WARM_INSIDE_PX2
        near = d2 <= reach * reach
        held = xy[on]
        labels = None
        if len(held) == len(centres):
            # Judged on the held boxes' own cells: k-means shares a hidden part's loss with the neighbours.
            labels = _nearest(pts, held)
            counts = np.bincount(labels, minlength=len(held))
            is_whole = counts.min() >= whole_px
        else:
            is_whole = pixel_counts.min() >= whole_px
        if is_whole and len(centres) >= int(near.sum()):
            # Every box shows whole: these centres replace those the blob held (not when it reads as
            # fewer boxes than they are: hidden so much that a box's worth is gone).
            self._whole_centres[color] = [c for c, n in zip(known, near.tolist(), strict=True) if not n] + [
                (x, y, frame) for x, y in centres.tolist()
            ]
            return centres, pixel_counts, None
        self._whole_centres[color] = [
            (c[0], c[1], frame) if n else c for c, n in zip(known, near.tolist(), strict=True)
        ]
        if labels is None or counts.min() == 0:
            return centres, pixel_counts, None
        step = np.column_stack((np.bincount(labels, weights=pts[:, 0]), np.bincount(labels, weights=pts[:, 1])))
        step /= counts[:, None]
        if centres_sse is None:
            centres_sse = _sse(pts, centres)
        if _sse(pts, step) > (1.0 + p.whole_split_sse_tol) * centres_sse:
            return centres, pixel_counts, None
        return step, counts, labels

    def _remember_lone(self, lone_whole: dict[str, list[_Blob]], a1_work: float, frame: int) -> None:
        """Keep this frame's lone whole boxes as known boxes; older ones stay while no new one lies
        within half a side of them (the same box seen again) and they lay in a blob lately."""
        half2 = 0.25 * a1_work
        for color in set(self._known) | set(lone_whole):
            new = [_KnownBox(b, b.xy_work, frame) for b in lone_whole.get(color, ())]
            old = [
                e
                for e in self._known.get(color, ())
                if frame - e.frame <= _WHOLE_CENTRE_MAX_FRAMES
                and all((e.xy[0] - k.xy[0]) ** 2 + (e.xy[1] - k.xy[1]) ** 2 > half2 for k in new)
            ]
            self._known[color] = old + new

    def _split_with_known(
        self, color: str, pix: _PixelSet, n: int, a1_work: float, frame: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """A merged blob of n boxes (pixels `pix`) in which some box is partly hidden and which holds
        some but not all of its boxes as known whole boxes (`_KnownBox`, nearly all of whose pixels
        are in it: still where they were, hardly hidden) -> (n,2) centres, (n,) pixel counts and
        (P,) each pixel's cell: a known box keeps its pixels and its centre, the others share the
        rest (k-means), so a box that arrives partly hidden gets exactly what shows of it. None when
        no such split applies.

        k-means would share the hidden part's loss with the known neighbour, moving the boundary
        into it; the split of the warm start and of `_split_under_cover` needs every box seen
        whole in the blob, which a box pushed into its group with the person behind it never is."""
        entries = [e for e in self._known.get(color, ()) if frame - e.frame <= _WHOLE_CENTRE_MAX_FRAMES]
        if not entries:
            return None
        pts = pix.pts
        labels = np.full(len(pts), -1, dtype=np.int64)
        u_all = pts[:, 0].astype(np.int64)
        v_all = pts[:, 1].astype(np.int64)
        used: list[_KnownBox] = []
        for e in entries:
            if e.square is None:
                # Two boxes partly hidden side by side can show one box's area; they fill no square.
                # Through pixel centres plus a pixel a side, a whole box's rectangle measures up to
                # ~1.3 box areas at 14 work pixels a side (its fringe counts too).
                rect = self._square_area(e.blob)
                e.square = rect is not None and rect <= _KNOWN_SQUARE_MAX_AREAS * a1_work
            if not e.square:
                continue
            own = e.pixels()
            inside = own.contains(u_all, v_all) & (labels < 0)
            if inside.sum() >= _KNOWN_OVERLAP_MIN * len(own.pts):
                labels[inside] = len(used)
                used.append(e)
        m = len(used)
        if not 1 <= m < n:
            return None
        free = labels < 0
        # Slivers along a known box's outline (its boundary pixels flip with noise) are its own.
        free_mask = np.zeros(pix.mask.shape, np.uint8)
        ox, oy = pix.origin
        free_mask[v_all[free] - oy, u_all[free] - ox] = 1
        opened = cv2.morphologyEx(free_mask, cv2.MORPH_OPEN, _CROSS)
        rest = free & (opened[v_all - oy, u_all - ox] != 0)
        k = n - m
        if int(rest.sum()) < 3 * k:
            return None
        known_xy = np.array([e.xy for e in used], dtype=np.float64)
        sliver = free & ~rest
        if sliver.any():
            labels[sliver] = _nearest(pts[sliver], known_xy)
        rest_pts = pts[rest]
        if k == 1:
            rest_xy = rest_pts.mean(axis=0, keepdims=True)
            labels[rest] = m
        else:
            rest_xy, _ = _kmeans(rest_pts, k, iters=self.params.kmeans_iters)
            labels[rest] = m + _nearest(rest_pts, rest_xy)
        for e in used:
            e.frame = frame
        counts = np.bincount(labels, minlength=n)
        return np.vstack((known_xy, rest_xy)), counts, labels

    def _work_to_px(self, xy_work: np.ndarray, x0: int, y0: int) -> np.ndarray:
        """(N,2) work pixels of the crop -> (N,2) image pixels."""
        return np.column_stack(
            (xy_work[:, 0] / self._sx + self._offset_px + x0, xy_work[:, 1] / self._sy + self._offset_px + y0)
        )

    def _world_hull(self, hull_work: np.ndarray, x0: int, y0: int) -> tuple[tuple[float, float], ...]:
        """`_work_to_px` then `ArenaCalibration.px_to_world`, in plain floats (a hull has a dozen points)."""
        a, off = self.arena, self._offset_px
        m, gx, gy = a.m_per_px, 1.0 / self._sx, 1.0 / self._sy
        return tuple(
            (((u * gx + off + x0) - a.cx_px) * m, (a.cy_px - (v * gy + off + y0)) * m) for u, v in hull_work.tolist()
        )

    def _measure(
        self, crop: np.ndarray, found: list[tuple[int, np.ndarray, tuple[int, int, int, int]]], grow: int
    ) -> list[_Blob]:
        """Blobs found as (class index, contour, bounding box) in find pixels, measured on work
        pixels: those of the blob's class within `grow` find pixels of its contour.

        Per blob only its window is reduced and its claimed region drawn; the windows sit side
        by side in one mosaic (few long rows: narrow images cost per row) so that the colour
        tests and the moments run once for all blobs, per-call overheads being larger than the
        pixel work on windows this small.
        """
        g, f = self._work_block, self._find_block
        r = f // g
        ch, cw = crop.shape[0] // f, crop.shape[1] // f
        # Windows (u0, v0, width, height, mosaic column) in find pixels, unclipped so that a
        # blob's ring never leaves its slot.
        wins = []
        s = 0
        for _, _, (bx, by, bw, bh) in found:
            wins.append((bx - grow, by - grow, bw + 2 * grow, bh + 2 * grow, s))
            s += bw + 2 * grow
        height = max(w[3] for w in wins)
        own = np.zeros((height, s), np.uint8)
        work = np.zeros((height * r, s * r, 3), np.uint8)
        method = DOWNSCALE_METHODS[self.params.downscale]
        for (ci, contour, _), (u0, v0, ww, wh, s) in zip(found, wins, strict=True):
            # The filled contour valued with the class bit, so that one AND with the label keeps
            # the pixels of the blob's own class.
            cv2.drawContours(own[:wh, s : s + ww], [contour], -1, 1 << ci, thickness=-1, offset=(-u0, -v0))
            a0, b0, a1, b1 = max(u0, 0), max(v0, 0), min(u0 + ww, cw), min(v0 + wh, ch)
            src = crop[f * b0 : f * b1, f * a0 : f * a1]
            dst = work[r * (b0 - v0) : r * (b1 - v0), r * (s + a0 - u0) : r * (s + a1 - u0)]
            if g == 1:
                dst[...] = src
            else:
                cv2.resize(src, (r * (a1 - a0), r * (b1 - b0)), dst=dst, interpolation=method)
        # Each slot holds one class bit value and the window reaches `grow` past the contour's
        # box, so the dilation claims the ring around each blob without crossing slots.
        own = cv2.dilate(own, self._square(2 * grow + 1))
        for k, j in _near_pairs(found, 2 * grow):
            # Another blob of the class within reach of the ring (boxes a few find pixels apart,
            # not bridged by the closing) takes back the part of the ring nearer to it than to
            # this blob, its inside included: a box's fringe and shaved corners stay its own.
            u0, v0, ww, wh, s = wins[k]
            # Distances on the window padded by the ring's reach, so that the other blob counts
            # even where its inside lies outside this window.
            pad = (-u0 + grow, -v0 + grow)
            here, there = (np.full((wh + 2 * grow, ww + 2 * grow), 255, np.uint8) for _ in range(2))
            cv2.drawContours(here, [found[k][1]], -1, 0, thickness=-1, offset=pad)
            cv2.drawContours(there, [found[j][1]], -1, 0, thickness=-1, offset=pad)
            # Chessboard distances: the metric of the square dilation that drew the ring.
            d_here = cv2.distanceTransform(here, cv2.DIST_C, 3)[grow:-grow, grow:-grow]
            d_there = cv2.distanceTransform(there, cv2.DIST_C, 3)[grow:-grow, grow:-grow]
            own[:wh, s : s + ww][d_there < d_here] = 0
        if self._gains is not None:
            work = balance(work, self._gains)
        label = self._label(cv2.cvtColor(work, cv2.COLOR_BGR2HSV))
        own = cv2.resize(own, (work.shape[1], work.shape[0]), interpolation=cv2.INTER_NEAREST)
        member = cv2.bitwise_and(label, own)
        # Per mosaic column: pixel count and sum of y; per slot: count, sum of x, sum of y.
        inside = cv2.compare(member, 0, cv2.CMP_NE)  # 0 / 255
        ys = np.arange(inside.shape[0], dtype=np.float32)
        cols = (np.vstack((np.ones_like(ys), ys)) @ inside).astype(np.float64)  # (2, mosaic width) x 255
        starts = [r * w[4] for w in wins]
        x = np.arange(inside.shape[1], dtype=np.float64) - np.repeat(starts, [r * w[2] for w in wins])
        sums = np.add.reduceat(np.vstack((cols, cols[0] * x)), starts, axis=1) / 255.0
        names = [c.name for c in self.params.colors]
        out = []
        for (ci, _, _), (u0, v0, ww, wh, s), n, sy, sx in zip(found, wins, *sums.tolist(), strict=True):
            if n < 1.0:
                continue
            origin = (r * u0, r * v0)
            slot = member[: r * wh, r * s : r * (s + ww)]
            out.append(_Blob(names[ci], (sx / n + origin[0], sy / n + origin[1]), n, member=slot, origin=origin))
        return out

    @property
    def prior_side_px(self) -> float:
        """The box side (image pixels) this detector assumes until it learns one."""
        return float(np.sqrt(self._prior_area))

    def learns_side_px(self, side_px: float) -> bool:
        """Whether a whole square box of this side (image pixels) lies inside the learning window, so
        that this detector learns its area; one outside it is measured against the prior only."""
        lo_side, hi_side = self._side_range_px
        return LEARN_AREA_LO * lo_side * lo_side <= side_px * side_px <= LEARN_AREA_HI * hi_side * hi_side

    def _learn(self, blobs: list[_Blob]) -> None:
        """Collect areas of blobs that look like one whole square; fix the median once enough."""
        p = self.params
        lo_side, hi_side = self._side_range_px
        scale_a = self._sx * self._sy
        lo_a, hi_a = LEARN_AREA_LO * lo_side * lo_side * scale_a, LEARN_AREA_HI * hi_side * hi_side * scale_a
        for b in blobs:
            if lo_a <= b.area_work <= hi_a and self._looks_square(b):
                self._learn_samples.append(b.area_work / scale_a)
        if len(self._learn_samples) >= p.learn_min_samples:
            self.single_box_area_px_ = float(np.median(self._learn_samples))

    def learn_floor(self, frame_bgr: np.ndarray) -> bool:
        """Measure the floor's colour (and the balance) on this (H,W,3) BGR frame now, rather than on
        the first frame detected: for a run that reports it before its first frame. Does nothing
        once measured, or with `white_balance` off; a dark frame leaves it to the frames detected.
        Returns whether the frame shows a scene: False for a uniform frame before the first detected
        (a blank lead-in, see `lead_in_frames_`), which is not measured either."""
        if not self._scene_seen and is_blank_frame(frame_bgr):
            return False
        if not self.params.white_balance or self.floor_bgr_ is not None:
            return True
        crop = self._arena_crop(frame_bgr)
        f = self._find_block
        self._learn_balance(self._reduce(crop, f, exact=f == self._work_block))
        return True

    def _arena_crop(self, frame_bgr: np.ndarray) -> np.ndarray:
        """The arena's bounding square of a (H,W,3) BGR frame (geometry set up for its size)."""
        if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3:
            raise ConfigError(f"box detection expects an (H,W,3) BGR frame, got shape {frame_bgr.shape}")
        if self._geometry_for != frame_bgr.shape[:2]:
            self._setup(frame_bgr.shape[:2])
        x0, x1, y0, y1 = self._crop
        return frame_bgr[y0:y1, x0:x1]

    def _learn_balance(self, small_bgr: np.ndarray) -> None:
        """Measure the floor's colour on one reduced frame and fix the gains that bring it back to a
        white-lit floor's (none when it is one)."""
        floor = floor_median_bgr(small_bgr, self._floor_sample)
        if floor is None or float(floor.mean()) < MIN_FLOOR_LEVEL:
            return  # a dark or empty frame (a fade-in): the next one is tried
        self.floor_bgr_ = (float(floor[0]), float(floor[1]), float(floor[2]))
        p = self.params
        gains = floor_gains(floor, max_gain=p.max_balance_gain, floor_hue_deg=p.floor_hue_deg,
                            floor_max_saturation=p.floor_max_saturation)
        if gains is not None:
            self.balance_gains_ = (float(gains[0]), float(gains[1]), float(gains[2]))
            self._gains = gains

    def _looks_square(self, b: _Blob) -> bool:
        """The blob is one piece that fills a rotated rectangle of nearly equal sides (one whole box, or
        a square block)."""
        return self._square_area(b) is not None

    def _square_area(self, b: _Blob) -> float | None:
        """The area (work pixels) of the nearly square rectangle the blob fills as one piece; None when
        it is not one."""
        p = self.params
        outlines = b.outlines()
        if len(outlines) != 1:
            return None  # the largest piece's rectangle would not hold the blob's area
        (_, _), (rw, rh), _ = cv2.minAreaRect(outlines[0])
        # A rectangle through boundary pixel centres is one pixel short per side.
        rw, rh = rw + 1.0, rh + 1.0
        if b.area_work / (rw * rh) >= p.square_min_fill and max(rw, rh) / min(rw, rh) <= p.square_max_aspect:
            return rw * rh
        return None


def _near_pairs(found: list[tuple[int, np.ndarray, tuple[int, int, int, int]]], reach: int) -> list[tuple[int, int]]:
    """Ordered pairs (k, j) of same-class blobs whose bounding boxes (x, y, w, h) come within
    `reach` pixels of each other (k != j)."""
    of_class: dict[int, list[int]] = {}
    for k, (ck, _, _) in enumerate(found):
        of_class.setdefault(ck, []).append(k)
    out = []
    for k, (ck, _, (xk, yk, wk, hk)) in enumerate(found):
        for j in of_class[ck]:
            xj, yj, wj, hj = found[j][2]
            if (
                j != k
                and xj < xk + wk + reach
                and xj + wj > xk - reach
                and yj < yk + hk + reach
                and yj + hj > yk - reach
            ):
                out.append((k, j))
    return out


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


# A blob read as two boxes that fills a square rectangle smaller than this many single-box areas is one
# box: a 2x2 block partly hidden still holds about three in its rectangle where it looks square at all.
_ONE_SQUARE_MAX_AREAS = 2.5

# A blob that exceeds its colour's remaining count by less than this many single-box areas is split
# into that count; one that exceeds it by more holds a box the count has missed.
_CAP_EXCESS_MAX = 0.75


# A previous centre on the blob (its pixel or a neighbour's, diagonals included) seeds its split.
_WARM_INSIDE_PX2 = 2.0
# Frames after which a whole split's centre that has lain near no merged blob since is dropped.
_WHOLE_CENTRE_MAX_FRAMES = 60

# Work pixels a whole box's visible hull may span beyond the root of its area along its own axes:
# a turned box's anti-aliased fringe adds 0.5-1.4 px (measured on rendered boxes of 14-20 px at
# 0, 20 and 40 degrees), the partial view's angle steps up to 3.4 % of the side.
_PARTIAL_EXTENT_SLACK_PX = 1.5


def _visible_hull(blob: _Blob) -> np.ndarray | None:
    """(K,2) float convex hull of all the blob's pixel centres in work pixels (an arm across a box
    may cut its member mask in pieces: the box holds them all), or None when degenerate."""
    contours = blob.outlines()
    if not contours:
        return None
    points = contours[0] if blob.contour is not None else np.vstack(contours) + np.asarray(blob.origin, dtype=np.int32)
    if len(points) < 3:
        return None
    return cv2.convexHull(points).reshape(-1, 2).astype(np.float64)


def _points_hull(pts: np.ndarray) -> np.ndarray | None:
    """(K,2) float convex hull of (P,2) pixel centres, or None when there are fewer than three."""
    if len(pts) < 3:
        return None
    return cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)


def _centres_inside(pix: _PixelSet, centres) -> np.ndarray:
    """The (m,2) of `centres` (x, y) that lie on the blob of pixels `pix` (within 1.5 px of one)."""
    if not len(centres):
        return np.zeros((0, 2))
    c = np.asarray(centres, dtype=np.float64)  # (M,2)
    return c[pix.min_d2(c, math.sqrt(_WARM_INSIDE_PX2)) <= _WARM_INSIDE_PX2]


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))

# A known box is taken to be in a merged blob, unmoved and hardly hidden, when this fraction of its
# pixels is in it: a shift by a tenth of a side, or a tenth of it hidden, leaves about 0.9.
_KNOWN_OVERLAP_MIN = 0.9
# A known box's blob fills a square rectangle of at most this many single-box areas.
_KNOWN_SQUARE_MAX_AREAS = 1.5
# Known boxes split merged blobs, and a split's cells make partial views, only where a box spans
# this many work pixels a side: below it, its outline pixels (4 sides' worth, flickering with noise
# and compression) are 40 % of it and more, nine tenths of a box's pixels found again say nothing
# about where it is, and a cell's hull little about where its square can be.
_CELL_MIN_SIDE_PX = 10.0


@dataclass(slots=True)
class _KnownBox:
    """A box seen whole on its own (`blob`, centre `xy` in work pixels), and the last frame in
    which it was so seen or found unmoved inside a merged blob."""

    blob: _Blob
    xy: tuple[float, float]
    frame: int
    square: bool | None = None  # whether the blob fills one box's square; None: not tested yet
    _pixels: _PixelSet | None = None

    def pixels(self) -> _PixelSet:
        if self._pixels is None:
            self._pixels = self.blob.pixel_set()
        return self._pixels


@dataclass(frozen=True, slots=True)
class _PixelSet:
    """A blob's pixels: `pts` (P,2) float (x, y) work coordinates, `edge` (E,2) those with a
    4-neighbour outside the blob, and the blob's `mask` ((h,w), nonzero inside) whose pixel (0, 0)
    is work pixel `origin`."""

    pts: np.ndarray
    edge: np.ndarray
    mask: np.ndarray
    origin: tuple[int, int]

    @classmethod
    def of_mask(cls, mask: np.ndarray, origin: tuple[int, int]) -> _PixelSet:
        inside = (mask != 0).astype(np.uint8)
        ys, xs = np.nonzero(inside)
        pts = np.column_stack((xs + origin[0], ys + origin[1])).astype(np.float64)
        # Pixels beyond the mask's border count as outside the blob.
        core = cv2.erode(inside, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        ey, ex = np.nonzero(inside > core)
        edge = np.column_stack((ex + origin[0], ey + origin[1])).astype(np.float64)
        return cls(pts, edge, inside, origin)

    def contains(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(P,) whether each work pixel (u, v), (P,) ints each, is one of the set's."""
        h, w = self.mask.shape
        du, dv = u - self.origin[0], v - self.origin[1]
        on = (du >= 0) & (du < w) & (dv >= 0) & (dv < h)
        on[on] = self.mask[dv[on], du[on]] != 0
        return on

    def min_d2(self, centres: np.ndarray, reach: float) -> np.ndarray:
        """`_min_d2(self.pts, centres, reach)`, from the edge pixels and the mask (inf, as there, for
        centres more than `reach` outside the pixels' bounding box).

        A pixel nearest to a point is either the grid point nearest to it (when that is in the
        blob) or an edge pixel: from any other pixel one step toward the point leads to a pixel
        at least as near, which is in the blob when all four neighbours are."""
        out = _min_d2(self.edge, centres, reach)
        if not len(centres) or not len(self.pts):
            return out
        gx = np.floor(centres[:, 0] + 0.5).astype(np.int64)
        gy = np.floor(centres[:, 1] + 0.5).astype(np.int64)
        on = self.contains(gx, gy) & np.isfinite(out)  # measured at all: within reach of the bounding box
        for m in np.flatnonzero(on).tolist():
            dx = float(gx[m]) - centres[m, 0]
            dy = float(gy[m]) - centres[m, 1]
            out[m] = min(out[m], dx * dx + dy * dy)
        return out


def _min_d2(pts: np.ndarray, centres: np.ndarray, reach: float) -> np.ndarray:
    """(M,) squared distance from each of (M,2) `centres` to the nearest of (P,2) pixels `pts`; inf for
    centres more than `reach` outside the pixels' bounding box (not measured)."""
    out = np.full(len(centres), np.inf)
    if not len(centres) or not len(pts):
        return out
    # Per coordinate: reductions over a column of a (P,2) array cost several times less than over its axis 0.
    x, y = pts[:, 0], pts[:, 1]
    cx, cy = centres[:, 0], centres[:, 1]
    near = np.flatnonzero(
        (cx >= x.min() - reach) & (cx <= x.max() + reach) & (cy >= y.min() - reach) & (cy <= y.max() + reach)
    )
    if len(near):
        d2 = np.subtract.outer(x, cx[near])
        d2 *= d2
        dy = np.subtract.outer(y, cy[near])
        dy *= dy
        d2 += dy
        out[near] = d2.min(axis=0)
    return out


def _kmeans(
    pts: np.ndarray, k: int, *, iters: int, warm: np.ndarray | None = None, warm_tol: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """`_kmeans_sse` without the sum of squares."""
    centres, counts, _ = _kmeans_sse(pts, k, iters=iters, warm=warm, warm_tol=warm_tol)
    return centres, counts


def _kmeans_sse(
    pts: np.ndarray, k: int, *, iters: int, warm: np.ndarray | None = None, warm_tol: float = 0.0
) -> tuple[np.ndarray, np.ndarray, float | None]:
    """k-means on (P,2) points -> ((k,2) centres, (k,) member counts, their within-cluster sum of
    squares `_sse` when it was computed on the way, else None), best of three seedings;
    with (k,2) `warm` centres, the split iterated from them unless its within-cluster sum of
    squares exceeds the best seeding's by more than the fraction `warm_tol`.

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

    `pts` must be distinct pixels of the unit grid (as `_PixelSet` gives them): the early return
    below relies on it. The warm split is tried first: when its sum of squares
    is within `warm_tol` of a lower bound on any split's (`_min_split_sse`), the seeded runs could
    not reject it and are skipped, which is the usual case for a group at rest.
    """
    k = min(k, pts.shape[0])
    # Converged when no centre moves by more than a hundredth of a (work) pixel.
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, iters, 0.01)
    pts32 = pts.astype(np.float32)
    warm_split = None
    warm_labels = _nearest(pts, warm) if warm is not None and len(warm) == k else None
    if warm_labels is not None and np.bincount(warm_labels, minlength=k).min() > 0:
        _, labels, warm_centres = _lloyd(pts, pts32, warm, criteria, labels=warm_labels)
        warm_sse = _sse(pts, warm_centres)
        warm_split = (warm_centres, np.bincount(labels, minlength=k), warm_sse)
        bound = _min_split_sse(pts.shape[0], k)
        if bound > 0.0 and warm_sse <= (1.0 + warm_tol) * bound:
            # No split of these pixels can beat it by more than warm_tol: the seeded runs below
            # would find a split that it is within warm_tol of, and keep it.
            return warm_split
    x, y = pts[:, 0], pts[:, 1]
    stride = max(1, int(np.sqrt(pts.shape[0] / (k * _KMEANS_POINTS_PER_CLUSTER))))
    sub = pts[((x.astype(np.int64) % stride) == 0) & ((y.astype(np.int64) % stride) == 0)] if stride > 1 else pts
    if sub.shape[0] < 2 * k:
        sub = pts
    sub32 = pts32 if sub is pts else sub.astype(np.float32)
    best: tuple[float, np.ndarray] | None = None
    for seeds in (_farthest_seeds(sub, k), _axis_seeds(sub, k), _grid_seeds(sub, k)):
        if seeds is None:
            continue
        sse, _, centres = _lloyd(sub, sub32, seeds, criteria)
        if best is None or sse < best[0] * (1.0 - 1e-6):
            best = (sse, centres)
    if best is None:  # unreachable: farthest-point seeds always exist
        raise ValueError("k-means needs at least one seeding")
    if sub is pts:
        centres, counts = best[1], np.bincount(_nearest(pts, best[1]), minlength=k)
    else:
        # The subsample's optimum is within a fraction of its stride of the full one's: a few
        # iterations on every point from there.
        _, labels, centres = _lloyd(pts, pts32, best[1], criteria)
        counts = np.bincount(labels, minlength=k)
    if warm_split is None:
        return centres, counts, None
    sse = _sse(pts, centres)
    if warm_sse <= (1.0 + warm_tol) * sse:
        return warm_split
    return centres, counts, sse


def _min_split_sse(n_pixels: int, k: int) -> float:
    """A lower bound on the within-cluster sum of squares of any split of n distinct pixels into k
    clusters (pixel units).

    A cluster of m pixels, each a unit square, covers area m; no region of area m has a smaller
    second moment about a point than a disc, m^2 / (2 pi), and each unit square adds 1/6 to its
    centre's squared distance: the cluster's sum is at least m^2 / (2 pi) - m / 6. Summed over
    clusters that is smallest with equal sizes (convexity). For k whole squares the true sum is
    k a^2 / 6 for squares of a pixels, 2 pi / 6 = 1.05 times the bound.
    """
    return (n_pixels * n_pixels / (2.0 * math.pi * k) - n_pixels / 6.0) * (1.0 - 1e-9)


def _lloyd(
    pts: np.ndarray, pts32: np.ndarray, seeds: np.ndarray, criteria, labels: np.ndarray | None = None
) -> tuple[float, np.ndarray, np.ndarray]:
    """OpenCV's Lloyd iterations on (P,2) points (`pts32` their float32 copy) from the nearest-seed
    labels of (k,2) `seeds` (`labels`, when the caller has them) -> (within-cluster sum of squares,
    (P,) labels, (k,2) float64 centres)."""
    labels = (_nearest(pts, seeds) if labels is None else labels).astype(np.int32).reshape(-1, 1)
    sse, labels, centres = cv2.kmeans(pts32, len(seeds), labels, criteria, 1, cv2.KMEANS_USE_INITIAL_LABELS)
    return float(sse), labels.ravel(), centres.astype(np.float64)


def _sse(pts: np.ndarray, centres: np.ndarray) -> float:
    """Within-cluster sum of squared distances of (P,2) points to their nearest of (k,2) centres."""
    d = pts - centres[_nearest(pts, centres)]
    return float(np.einsum("ij,ij->", d, d))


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
