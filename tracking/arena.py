"""Arena calibration: the circle where the floor meets the wall, found in the first frames.

The person moves, the arena does not, so a per-pixel median of a few frames shows the empty
floor. Circle candidates come from a Hough transform on that background; each candidate is
then refined by casting rays from its centre and locating, on every ray, the first step away
from the floor colour (floor -> wall). A robust least-squares circle through those edge points
is the calibration. A candidate is accepted only when most rays agree with one circle, which
is what rejects uniform images, noise and round clutter.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.errors import InputError
from pipeline.records import ArenaCalibration
from pipeline.validation import check_range

NO_ARENA_HINT = "pass --arena-px CX,CY,R"


@dataclass(frozen=True, slots=True)
class ArenaParams:
    """Settings of the floor-edge search. Radii are fractions of the frame height (`_h`) or of
    the candidate circle's radius (`_r`)."""

    max_frames: int = 15  # frames entering the background median (process hands it 2 s, at most 24 frames)
    work_height_px: int = 600  # the search runs on the median downscaled to at most this height
    hough_height_px: int = 240  # circle candidates are searched at most this tall
    max_edge_frac: float = 0.2  # a Canny pass with more edge pixels than this is skipped
    min_radius_h: float = 0.2  # smallest floor radius considered, fraction of the frame height
    max_radius_h: float = 0.65  # largest floor radius considered
    max_candidates: int = 8  # Hough circles refined per pass
    n_rays: int = 360  # radial rays cast from a candidate centre to find the floor edge
    ray_start_r: float = 0.6  # rays sample radii from ray_start_r * r ...
    ray_end_r: float = 1.35  # ... to ray_end_r * r of the candidate
    floor_end_r: float = 0.85  # the ray's floor colour is its median from ray_start_r to here
    plateau_r: float = 0.02  # after a first crossing, the wall level is the max over this radial span
    wall_run_r: float = 0.25  # the floor edge is a crossing after which the ray stays off the floor this long
    wall_gap_px: float = 3.0  # ... dips to the floor's shade shorter than this (a blurred step) not counted
    min_step_lab: float = 6.0  # smallest floor->wall colour step (CIELAB units) counted as an edge
    inlier_tol_r: float = 0.015  # an edge point is an inlier within this distance of the circle
    min_inlier_frac: float = 0.55  # fraction of rays that must agree with the fitted circle

    def __post_init__(self) -> None:
        check_range("arena", "max_frames", self.max_frames, 1, 1000)
        check_range("arena", "work_height_px", self.work_height_px, 120, 4320)
        check_range("arena", "hough_height_px", self.hough_height_px, 60, 4320)
        check_range("arena", "max_edge_frac", self.max_edge_frac, 0.001, 1.0)
        check_range("arena", "min_radius_h", self.min_radius_h, 0.05, 1.0)
        check_range("arena", "max_radius_h", self.max_radius_h, self.min_radius_h, 1.5)
        check_range("arena", "max_candidates", self.max_candidates, 1, 100)
        check_range("arena", "n_rays", self.n_rays, 16, 10000)
        check_range("arena", "ray_start_r", self.ray_start_r, 0.1, 0.95)
        check_range("arena", "ray_end_r", self.ray_end_r, 1.05, 3.0)
        check_range("arena", "floor_end_r", self.floor_end_r, self.ray_start_r + 0.05, 0.95)
        check_range("arena", "plateau_r", self.plateau_r, 0.0, 0.2)
        check_range("arena", "wall_run_r", self.wall_run_r, 0.0, self.ray_end_r - 1.0)
        check_range("arena", "wall_gap_px", self.wall_gap_px, 0.0, 100.0)
        check_range("arena", "min_step_lab", self.min_step_lab, 0.5, 100.0)
        check_range("arena", "inlier_tol_r", self.inlier_tol_r, 0.001, 0.2)
        check_range("arena", "min_inlier_frac", self.min_inlier_frac, 0.1, 1.0)


def arena_from_override(cx: float, cy: float, r: float, *, radius_m: float) -> ArenaCalibration:
    """A calibration from a user-given floor circle (pixels) and the floor radius in metres."""
    if not r > 0:
        raise InputError(f"arena radius must be > 0 pixels, got {r}")
    if not radius_m > 0:
        raise InputError(f"arena radius must be > 0 metres, got {radius_m}")
    return ArenaCalibration(cx_px=float(cx), cy_px=float(cy), r_px=float(r), radius_m=float(radius_m))


# A frame shows no scene (a black or grey lead-in: the camera starting, a cut) when its grey levels,
# averaged over blocks of about a fiftieth of its width, vary by less than this: an arena's wall ring,
# floor and background differ by tens of levels even in a dark exposure, and sensor noise averages out.
BLANK_MAX_STD = 2.0
_BLANK_WORK_WIDTH_PX = 48


def is_blank_frame(frame_bgr: np.ndarray) -> bool:
    """Whether an (H,W,3) BGR frame is uniform (shows no scene), by `BLANK_MAX_STD`."""
    h, w = frame_bgr.shape[:2]
    work_w = min(w, _BLANK_WORK_WIDTH_PX)
    small = cv2.resize(frame_bgr, (work_w, max(1, round(h * work_w / w))), interpolation=cv2.INTER_AREA)
    return float(cv2.cvtColor(small, cv2.COLOR_BGR2GRAY).std()) < BLANK_MAX_STD


def calibrate_arena(
    frames: list[np.ndarray], *, radius_m: float, params: ArenaParams | None = None
) -> ArenaCalibration:
    """Find the floor-edge circle in `frames` ((H,W,3) uint8 BGR, same size; a few spread over the
    start of the video). Raises InputError when no arena circle can be found."""
    p = params if params is not None else ArenaParams()
    if not radius_m > 0:
        raise InputError(f"arena radius must be > 0 metres, got {radius_m}")
    small = _background(frames, p.max_frames, p.work_height_px)
    h, w = np.asarray(frames[0]).shape[:2]
    sx = small.shape[1] / w
    sy = small.shape[0] / h
    lab = cv2.cvtColor(cv2.GaussianBlur(small, (0, 0), 1.0).astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab)
    best: tuple[float, np.ndarray] | None = None
    for cand in _hough_candidates(small, p):
        fit = _refine(lab, cand, p)
        if fit is not None and (best is None or fit[0] > best[0]):
            best = fit
    if best is None:
        raise InputError(
            f"no arena circle found in {len(frames)} frame{'s' if len(frames) != 1 else ''} of the video's start; "
            f"{NO_ARENA_HINT}"
        )
    cx, cy, r = best[1]
    # Work pixel centres map back through (x + 0.5) / s - 0.5; the radius scales by the mean factor.
    return ArenaCalibration(
        cx_px=float((cx + 0.5) / sx - 0.5),
        cy_px=float((cy + 0.5) / sy - 0.5),
        r_px=float(r * 2.0 / (sx + sy)),
        radius_m=float(radius_m),
    )


def _background(frames: list[np.ndarray], max_frames: int, work_height_px: int) -> np.ndarray:
    """Per-pixel median of up to `max_frames` evenly spaced frames, each first downscaled to at
    most `work_height_px` rows -> (h,w,3) uint8."""
    if len(frames) == 0:
        raise InputError(f"no frames to calibrate the arena from; {NO_ARENA_HINT}")
    shapes = {np.asarray(f).shape for f in frames}
    if len(shapes) != 1:
        raise InputError(f"frames differ in size {sorted(shapes)}; cannot calibrate the arena")
    shape = shapes.pop()
    if len(shape) != 3 or shape[2] != 3:
        raise InputError(f"expected BGR frames of shape (H,W,3), got {shape}")
    h, w = shape[:2]
    scale = min(1.0, work_height_px / h)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    idx = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), max_frames)).round().astype(int))
    small = [
        np.asarray(frames[i], dtype=np.uint8)
        if scale == 1.0
        else cv2.resize(np.asarray(frames[i], dtype=np.uint8), size, interpolation=cv2.INTER_AREA)
        for i in idx
    ]
    if len(small) == 1:
        return small[0]
    return np.median(np.stack(small), axis=0).astype(np.uint8)


def _hough_candidates(small: np.ndarray, p: ArenaParams) -> list[tuple[float, float, float]]:
    """Circle candidates (cx, cy, r) in `small`'s pixels, strongest first, from a few Canny thresholds.

    The Hough transform runs on a copy at most `hough_height_px` tall: its cost grows with the
    cube of the size, and the ray refinement only needs a centre within a few percent.
    """
    f = min(1.0, p.hough_height_px / small.shape[0])
    img = (
        small
        if f == 1.0
        else cv2.resize(
            small, (max(1, round(small.shape[1] * f)), max(1, round(small.shape[0] * f))), interpolation=cv2.INTER_AREA
        )
    )
    h = img.shape[0]
    gray = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (0, 0), 1.5)
    out: list[tuple[float, float, float]] = []
    for canny_high in (80, 40, 20):
        # An image full of edges (noise, clutter) is no overhead arena view, and would make the
        # Hough accumulator very slow.
        if np.count_nonzero(cv2.Canny(gray, canny_high / 2, canny_high)) > p.max_edge_frac * gray.size:
            continue
        circles = cv2.HoughCircles(
            gray,
            cv2.HOUGH_GRADIENT,
            dp=1.0,
            minDist=max(4.0, 0.05 * h),
            param1=canny_high,
            param2=max(10, int(0.1 * h)),
            minRadius=int(p.min_radius_h * h),
            maxRadius=int(np.ceil(p.max_radius_h * h)),
        )
        if circles is not None:
            for cx, cy, r in circles[0][: p.max_candidates]:
                cand = ((cx + 0.5) / f - 0.5, (cy + 0.5) / f - 0.5, r / f)
                # Skip near-duplicates of a candidate already queued.
                if all(abs(cand[0] - a) + abs(cand[1] - b) + abs(cand[2] - c) > 0.03 * h / f for a, b, c in out):
                    out.append((float(cand[0]), float(cand[1]), float(cand[2])))
    return out


def _refine(lab: np.ndarray, cand: tuple[float, float, float], p: ArenaParams) -> tuple[float, np.ndarray] | None:
    """Ray-cast refinement of one candidate on the (H,W,3) float CIELAB background.

    Returns (inlier fraction, [cx, cy, r]) in work pixels, or None when the rays do not agree.
    Two passes: the second casts rays from the first pass's centre.
    """
    cx, cy, r = cand
    result = None
    for _ in range(2):
        pts = _ray_edges(lab, cx, cy, r, p)
        if pts.shape[0] < p.min_inlier_frac * p.n_rays:
            return None
        fit = _robust_circle(pts, tol_r=p.inlier_tol_r)
        if fit is None:
            return None
        (cx, cy, r), inlier_frac_of_pts = fit
        frac = inlier_frac_of_pts * pts.shape[0] / p.n_rays
        if frac < p.min_inlier_frac:
            return None
        result = (frac, np.array([cx, cy, r]))
    return result


def _ray_edges(lab: np.ndarray, cx: float, cy: float, r: float, p: ArenaParams) -> np.ndarray:
    # A candidate near the frame's edge has rays that lie outside the image over their inner part:
    # their statistics are NaN and the ray gives no point, which is the intended outcome.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "All-NaN slice encountered", RuntimeWarning)
        return _ray_edges_of(lab, cx, cy, r, p)


def _ray_edges_of(lab: np.ndarray, cx: float, cy: float, r: float, p: ArenaParams) -> np.ndarray:
    """(K,2) edge points (x, y), at most one per ray: the first floor->wall colour step.

    On each ray the colour distance D(rho) to the floor colour is sampled; the edge is where D
    reaches half of the level found just past the first clear rise (the 50% point of a blurred
    step is the step's position). The rise counted is the first after which the ray stays off
    the floor for `wall_run_r` radii (wall, then surround or the frame's border): a box the ray
    crosses is floor again behind it, and taking its near side, or a ray that starts inside a
    box, would lose the ray; dips shorter than `wall_gap_px` (the blurred wall -> surround step
    through the floor's shade) do not end the run. A ray with no such rise (a surround of the floor's colour behind a
    thin wall) takes its first rise.
    """
    step_px = 0.5
    rho = np.arange(p.ray_start_r * r, p.ray_end_r * r, step_px, dtype=np.float32)
    ang = np.linspace(0.0, 2 * np.pi, p.n_rays, endpoint=False, dtype=np.float32)
    map_x = (cx + np.cos(ang)[:, None] * rho[None, :]).astype(np.float32)
    map_y = (cy + np.sin(ang)[:, None] * rho[None, :]).astype(np.float32)
    samples = cv2.remap(lab, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    # The floor colour is taken per ray, on its inner part, so a lighting gradient across the
    # arena does not read as an edge.
    n_inner = max(2, int(np.searchsorted(rho, p.floor_end_r * r)))
    floor_lab = np.nanmedian(samples[:, :n_inner], axis=1)  # (K, 3)
    dist = np.linalg.norm(samples - floor_lab[:, None, :], axis=2)  # (K, M); NaN outside the image
    # Boxes are a small part of the floor, so the 80th percentile measures texture and noise.
    noise = float(np.nanmedian(nan_quantile_rows(dist[:, :n_inner], 0.8)))
    t_low = max(p.min_step_lab, 3.0 * noise)
    above = np.nan_to_num(dist, nan=0.0) > t_low
    has = above.any(axis=1)
    m = rho.shape[0]
    idx_cols = np.arange(m)[None, :]
    # Off the floor: above the threshold, or outside the image (the arena is fully in view).
    off = above | np.isnan(dist)
    rise = above & np.concatenate((np.zeros((off.shape[0], 1), bool), ~off[:, :-1]), axis=1)
    # A wall lighter than the floor before a darker surround (or the reverse) passes through the
    # floor's shade in the blur between them: such short dips do not end the run.
    gap = int(round(p.wall_gap_px / step_px))
    off_run = off
    if gap >= 1:
        kernel = np.ones((1, gap + 2), np.uint8)
        off_run = cv2.morphologyEx(off.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool) | off
    lasting = rise & (_run_lengths(off_run) >= max(1, int(round(p.wall_run_r * r / step_px))))
    first = np.where(lasting.any(axis=1), np.argmax(lasting, axis=1), np.argmax(above, axis=1))
    on_floor_before = ~off & (idx_cols < first[:, None])
    span = max(1, int(round(p.plateau_r * r / step_px)))
    cols = np.clip(first[:, None] + np.arange(span + 1)[None, :], 0, m - 1)
    plateau = np.nanmax(np.take_along_axis(dist, cols, axis=1), axis=1)
    before = np.where(on_floor_before, dist, np.nan)
    before[:, 0] = np.where(np.isnan(before[:, 0]), 0.0, before[:, 0])
    base = np.nanmedian(before, axis=1)
    half = 0.5 * (base + plateau)
    # Walk back from the crossing to where D last stood below half: sub-sample interpolation.
    above_half = np.nan_to_num(dist, nan=0.0) >= half[:, None]
    below_before = ~above_half & ~np.isnan(dist) & (idx_cols < first[:, None])
    foot = np.where(below_before.any(axis=1), m - 1 - np.argmax(below_before[:, ::-1], axis=1), 0)
    search = above_half & (idx_cols <= cols[:, -1:]) & (idx_cols > foot[:, None])
    j = np.argmax(search, axis=1)
    ok = has & search.any(axis=1) & (j > 0) & np.isfinite(plateau)
    rows = np.nonzero(ok)[0]
    j = j[rows]
    d0 = dist[rows, j - 1]
    d1 = dist[rows, j]
    frac = np.clip((half[rows] - d0) / np.maximum(d1 - d0, 1e-6), 0.0, 1.0)
    rho_edge = rho[j - 1] + frac * step_px
    good = np.isfinite(rho_edge)
    rows, rho_edge = rows[good], rho_edge[good]
    return np.column_stack((cx + np.cos(ang[rows]) * rho_edge, cy + np.sin(ang[rows]) * rho_edge))


def nan_quantile_rows(a: np.ndarray, q: float) -> np.ndarray:
    """`np.nanquantile(a, q, axis=1)` (linear method) of a (K,M) float array, value for value, without
    numpy's row-by-row Python loop for arrays holding NaN (tens of times slower on a ray fan); NaN for
    a row of NaNs only."""
    ordered = np.sort(a, axis=1)  # NaNs last
    n = np.maximum(np.count_nonzero(~np.isnan(a), axis=1), 1)
    h = (n - 1) * q
    lo = np.floor(h).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    gamma = h - lo
    a_lo = np.take_along_axis(ordered, lo[:, None], axis=1)[:, 0]
    a_hi = np.take_along_axis(ordered, hi[:, None], axis=1)[:, 0]
    diff = a_hi - a_lo
    # numpy's lerp, from the nearer end, its weight rounded to the data's dtype as a Python float is
    return np.where(gamma >= 0.5, a_hi - diff * (1.0 - gamma).astype(a.dtype), a_lo + diff * gamma.astype(a.dtype))


def _run_lengths(flags: np.ndarray) -> np.ndarray:
    """(K,M) bool -> (K,M) int: how many consecutive True values start at each position, along rows."""
    rev = flags[:, ::-1].astype(np.int32)
    count = np.cumsum(rev, axis=1)
    # Subtract the count reached at the latest False so far (scanning from the row's end).
    reset = np.maximum.accumulate(np.where(rev == 0, count, 0), axis=1)
    return (count - reset)[:, ::-1]


def _fit_circle(pts: np.ndarray) -> np.ndarray | None:
    """Algebraic (Kasa) circle fit: x^2 + y^2 = 2a x + 2b y + c, least squares. (N,2) -> [a, b, r]."""
    if pts.shape[0] < 3:
        return None
    x, y = pts[:, 0], pts[:, 1]
    a_mat = np.column_stack((2 * x, 2 * y, np.ones_like(x)))
    sol, *_ = np.linalg.lstsq(a_mat, x * x + y * y, rcond=None)
    a, b, c = sol
    r2 = c + a * a + b * b
    if not r2 > 0:
        return None
    return np.array([a, b, np.sqrt(r2)])


def _robust_circle(pts: np.ndarray, *, tol_r: float) -> tuple[np.ndarray, float] | None:
    """Iteratively trimmed circle fit on (N,2) points -> ([cx, cy, r], inlier fraction).

    Starts from a fit to all points and shrinks the tolerance from a wide band to `tol_r * r`,
    so edges of boxes against the wall and the wall's outer edge are dropped as outliers.
    """
    circle = _fit_circle(pts)
    if circle is None:
        return None
    inl = np.ones(pts.shape[0], dtype=bool)
    for band in (0.15, 0.08, 0.04, tol_r, tol_r):
        res = np.abs(np.hypot(pts[:, 0] - circle[0], pts[:, 1] - circle[1]) - circle[2])
        # A median-based band as well, so a good fit is not held back by the fixed schedule.
        tol = max(tol_r * circle[2], min(band * circle[2], 3.0 * 1.4826 * float(np.median(res))))
        inl = res <= tol
        refit = _fit_circle(pts[inl])
        if refit is None:
            return None
        circle = refit
    res = np.abs(np.hypot(pts[:, 0] - circle[0], pts[:, 1] - circle[1]) - circle[2])
    inl = res <= max(tol_r * circle[2], 1.0)
    return circle, float(inl.mean())
