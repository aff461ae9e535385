"""Geometry of the synthetic world: the circular arena, square boxes and the goal slot layouts.

World frame as in `pipeline.records`: metres, origin at the arena centre, x right, y up,
angles counter-clockwise. A box is a square given by its centre `xy_m`, its rotation
`angle_rad` and its side `side_m`; squares have a quarter-turn symmetry, so angles are only
meaningful modulo pi/2.

Goal layouts return one target pose per box ("slot"); boxes are matched to slots with the
Hungarian method on centre distance, so the person moves every box the least in total.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from pipeline.records import COLORS, LABELS

WALL_THICKNESS_R = 0.04  # wall thickness as a fraction of the floor radius
QUARTER_TURN = np.pi / 2


@dataclass(frozen=True, slots=True)
class Arena:
    """The circular floor; `radius_m` is where floor meets wall."""

    radius_m: float

    @property
    def wall_thickness_m(self) -> float:
        return WALL_THICKNESS_R * self.radius_m


@dataclass(frozen=True, slots=True)
class Targets:
    """One target pose per box for a goal: `xy_m` (N,2) metres, `angle_rad` (N,)."""

    label: str
    xy_m: np.ndarray
    angle_rad: np.ndarray


class LayoutError(RuntimeError):
    """No valid slot layout could be drawn (a bug in the size limits, not a user error)."""


# --- squares -----------------------------------------------------------------------------------


def square_corners(xy_m: np.ndarray, angle_rad: np.ndarray, side_m: np.ndarray) -> np.ndarray:
    """Corners of squares: (M,2), (M,), (M,) -> (M,4,2) metres, counter-clockwise."""
    xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    angle = np.broadcast_to(np.asarray(angle_rad, dtype=float), xy_m.shape[:1])
    half = 0.5 * np.broadcast_to(np.asarray(side_m, dtype=float), xy_m.shape[:1])
    local = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])  # (4,2)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (M,2,2)
    return xy_m[:, None, :] + half[:, None, None] * np.einsum("mij,kj->mki", rot, local)


def square_gap(
    xy_a: np.ndarray,
    angle_a: np.ndarray,
    side_a: np.ndarray,
    xy_b: np.ndarray,
    angle_b: np.ndarray,
    side_b: np.ndarray,
) -> np.ndarray:
    """Separating-axis gap between pairs of squares, (M,2),(M,),(M,) x2 -> (M,) metres.

    The largest separation of the two squares' projections over the four face normals:
    positive means the squares are apart by at least that much (a lower bound on their
    distance), zero touching, negative overlapping (minus the smallest penetration depth).
    Inputs broadcast against each other.
    """
    xy_a, xy_b = np.broadcast_arrays(np.asarray(xy_a, dtype=float), np.asarray(xy_b, dtype=float))
    aa, ab, sa, sb = np.broadcast_arrays(
        np.asarray(angle_a, dtype=float),
        np.asarray(angle_b, dtype=float),
        np.asarray(side_a, dtype=float),
        np.asarray(side_b, dtype=float),
    )
    d = xy_b - xy_a  # (...,2)
    gap = np.full(d.shape[:-1], -np.inf)
    for ang in (aa, aa + QUARTER_TURN, ab, ab + QUARTER_TURN):
        ux, uy = np.cos(ang), np.sin(ang)
        # Projection half-width of a square of half-side h at angle t onto u:
        # h * (|u . e1(t)| + |u . e2(t)|).
        ra = 0.5 * sa * (np.abs(np.cos(ang - aa)) + np.abs(np.sin(ang - aa)))
        rb = 0.5 * sb * (np.abs(np.cos(ang - ab)) + np.abs(np.sin(ang - ab)))
        sep = np.abs(d[..., 0] * ux + d[..., 1] * uy) - ra - rb
        gap = np.maximum(gap, sep)
    return gap


def corner_radius(xy_m: np.ndarray, angle_rad: np.ndarray, side_m: np.ndarray) -> np.ndarray:
    """Distance of each square's farthest corner from the arena centre: -> (M,) metres."""
    corners = square_corners(xy_m, angle_rad, side_m)
    return np.linalg.norm(corners, axis=-1).max(axis=-1)


def equivalent_angle(current_rad: np.ndarray, target_rad: np.ndarray) -> np.ndarray:
    """`target + k*pi/2` closest to `current` (a square looks the same after a quarter turn)."""
    current = np.asarray(current_rad, dtype=float)
    target = np.asarray(target_rad, dtype=float)
    k = np.round((current - target) / QUARTER_TURN)
    return target + k * QUARTER_TURN


def angle_error(a_rad: np.ndarray, b_rad: np.ndarray) -> np.ndarray:
    """Smallest rotation between two square orientations, in [0, pi/4] radians."""
    diff = np.asarray(a_rad, dtype=float) - np.asarray(b_rad, dtype=float)
    return np.abs(diff - np.round(diff / QUARTER_TURN) * QUARTER_TURN)


def pairwise_min_gap(xy_m: np.ndarray, angle_rad: np.ndarray, side_m: np.ndarray) -> float:
    """Smallest separating-axis gap over all pairs of N squares (inf when N < 2), metres."""
    n = len(xy_m)
    if n < 2:
        return float("inf")
    i, j = np.triu_indices(n, k=1)
    return float(square_gap(xy_m[i], angle_rad[i], side_m[i], xy_m[j], angle_rad[j], side_m[j]).min())


# --- box sizes and start positions --------------------------------------------------------------


def max_line_side_m(radius_m: float, n_boxes: int, gap_side: float, size_spread: float) -> float:
    """Largest nominal box side for which `n_boxes` fit evenly spaced on a chord through the centre.

    Needs (n-1) * (s_max + gap) <= 2 * half_length with half_length from `line_half_length_m`.
    Solved by bisection since the relation is monotone in the side.
    """
    lo, hi = 0.0, radius_m
    for _ in range(60):
        s = 0.5 * (lo + hi)
        s_max = s * (1.0 + size_spread)
        gap = gap_side * s
        hl = line_half_length_m(radius_m, 0.0, s_max, 0.5 * gap)
        ok = hl > 0 and (n_boxes - 1) * (s_max + 2.0 * gap) <= 2.0 * hl
        lo, hi = (s, hi) if ok else (lo, s)
    return lo


def line_half_length_m(radius_m: float, offset_m: float, side_max_m: float, margin_m: float) -> float:
    """Half-length of the chord at `offset_m` along which square centres keep all corners inside.

    A line-aligned square at (t, d) has its far corner at (|t| + s/2, |d| + s/2); it must lie
    within radius - margin.
    """
    reach = radius_m - margin_m
    half = 0.5 * side_max_m
    inner = reach**2 - (abs(offset_m) + half) ** 2
    if inner <= 0:
        return -1.0
    return float(np.sqrt(inner) - half)


def random_start_poses(
    rng: np.random.Generator, arena: Arena, side_m: np.ndarray, min_gap_m: float, *, max_tries: int = 20000
) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping random box poses inside the arena: -> xy (N,2) metres, angle (N,) radians."""
    n = len(side_m)
    xy = np.zeros((n, 2))
    ang = np.zeros(n)
    placed = 0
    for _ in range(max_tries):
        if placed == n:
            break
        r = arena.radius_m * np.sqrt(rng.uniform(0.0, 1.0))
        phi = rng.uniform(0.0, 2 * np.pi)
        p = np.array([r * np.cos(phi), r * np.sin(phi)])
        a = rng.uniform(0.0, QUARTER_TURN)
        s = side_m[placed]
        if corner_radius(p[None], np.array([a]), np.array([s]))[0] > arena.radius_m - min_gap_m:
            continue
        if placed:
            gaps = square_gap(p[None], a, s, xy[:placed], ang[:placed], side_m[:placed])
            if gaps.min() < min_gap_m:
                continue
        xy[placed], ang[placed] = p, a
        placed += 1
    if placed < n:
        raise LayoutError(f"could not place {n} boxes without overlap")
    return xy, ang


# --- goal layouts ------------------------------------------------------------------------------


def _assign(box_xy: np.ndarray, slot_xy: np.ndarray) -> np.ndarray:
    """Hungarian assignment on distance: (N,2), (K,2) with K >= N -> (N,) slot index per box."""
    cost = np.linalg.norm(box_xy[:, None, :] - slot_xy[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(len(box_xy), dtype=int)
    out[rows] = cols
    return out


def line_targets(
    rng: np.random.Generator,
    arena: Arena,
    box_xy: np.ndarray,
    box_angle: np.ndarray,
    side_m: np.ndarray,
    gap_m: float,
    *,
    max_offset_r: float = 0.6,
) -> Targets:
    """Boxes evenly spaced along a random chord (random angle and offset), aligned with it."""
    n = len(side_m)
    s_max = float(side_m.max())
    margin = 0.5 * gap_m
    need_half = 0.5 * (n - 1) * (s_max + 2.0 * gap_m)
    # Largest |offset| whose chord still holds the boxes (inverse of line_half_length_m).
    reach = arena.radius_m - margin
    d_fit = np.sqrt(max(reach**2 - (need_half + 0.5 * s_max) ** 2, 0.0)) - 0.5 * s_max
    d_max = max(0.0, min(max_offset_r * arena.radius_m, d_fit))
    theta = rng.uniform(0.0, np.pi)
    offset = rng.uniform(-d_max, d_max)
    half = line_half_length_m(arena.radius_m, offset, s_max, margin)
    if half < need_half - 1e-9:
        raise LayoutError("boxes do not fit on the line; the box side limit is wrong")
    u = np.array([np.cos(theta), np.sin(theta)])
    normal = np.array([-u[1], u[0]])
    t = np.linspace(-half, half, n) if n > 1 else np.zeros(1)
    slots = offset * normal[None, :] + t[:, None] * u[None, :]
    idx = _assign(box_xy, slots)
    angle = equivalent_angle(box_angle, np.full(n, theta))
    return Targets("to-line", slots[idx], angle)


def wall_slot_xy(phi_rad: np.ndarray, side_m: np.ndarray, radius_m: float, margin_m: float) -> np.ndarray:
    """Centre of a square pressed flat against the wall at bearing phi: -> (...,2) metres.

    The square's outer corners (rho + s/2, +-s/2) in the radial frame touch radius - margin.
    """
    half = 0.5 * np.asarray(side_m, dtype=float)
    rho = np.sqrt((radius_m - margin_m) ** 2 - half**2) - half
    return np.stack([rho * np.cos(phi_rad), rho * np.sin(phi_rad)], axis=-1)


def wall_targets(
    rng: np.random.Generator,
    arena: Arena,
    box_xy: np.ndarray,
    box_angle: np.ndarray,
    side_m: np.ndarray,
    gap_m: float,
) -> Targets:
    """Every box pushed flat against the wall, at evenly spaced candidate bearings (random phase)."""
    n = len(side_m)
    s_max = float(side_m.max())
    margin = 0.5 * gap_m
    k = int(2 * np.pi * (arena.radius_m - s_max) / (s_max + 2.0 * gap_m))
    while k > n:
        # Adjacent slots of the largest boxes must keep the gap (inner corners are closest).
        step = 2 * np.pi / k
        xy = wall_slot_xy(np.array([0.0, step]), np.array([s_max, s_max]), arena.radius_m, margin)
        if square_gap(xy[0], 0.0, s_max, xy[1], step, s_max) >= gap_m:
            break
        k -= 1
    if k < n:
        raise LayoutError("boxes do not fit along the wall; the box side limit is wrong")
    phi = rng.uniform(0.0, 2 * np.pi) + 2 * np.pi * np.arange(k) / k
    # Slot centres depend on each box's own side, so the cost is built per box.
    cand = wall_slot_xy(phi[None, :], side_m[:, None], arena.radius_m, margin)  # (N,K,2)
    cost = np.linalg.norm(cand - box_xy[:, None, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    idx = np.empty(n, dtype=int)
    idx[rows] = cols
    xy = cand[np.arange(n), idx]
    angle = equivalent_angle(box_angle, phi[idx])
    return Targets("to-wall", xy, angle)


def grid_offsets(n: int, cell_m: float) -> np.ndarray:
    """Compact grid of n cells (rows of ceil(sqrt(n)), last row centred): -> (n,2) metres."""
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    out = []
    for r in range(rows):
        count = cols if r < rows - 1 else n - cols * (rows - 1)
        for j in range(count):
            out.append(((j - 0.5 * (count - 1)) * cell_m, (r - 0.5 * (rows - 1)) * cell_m))
    return np.asarray(out, dtype=float)


def group_targets(
    rng: np.random.Generator,
    arena: Arena,
    box_xy: np.ndarray,
    box_angle: np.ndarray,
    side_m: np.ndarray,
    colors: list[str],
    gap_m: float,
    *,
    max_tries: int = 500,
) -> Targets:
    """One compact grid per colour (neighbours `gap_m` apart) at three well separated places."""
    n = len(side_m)
    colors_arr = np.asarray(colors)
    present = [c for c in COLORS if np.any(colors_arr == c)]
    members = {c: np.flatnonzero(colors_arr == c) for c in present}
    s_max = float(side_m.max())
    margin = 0.5 * gap_m
    for _ in range(max_tries):
        phi0 = rng.uniform(0.0, 2 * np.pi)
        m = len(present)
        centres = []
        for k in range(m):
            phi = phi0 + 2 * np.pi * k / m + rng.uniform(-0.3, 0.3)
            rho = rng.uniform(0.35, 0.65) * arena.radius_m
            centres.append((rho * np.cos(phi), rho * np.sin(phi)))
        centres = np.asarray(centres)
        thetas = rng.uniform(0.0, QUARTER_TURN, size=m)
        # cluster_slots[c][k]: slots of colour c if it went to cluster k.
        slots: dict[str, list[np.ndarray]] = {}
        cost = np.zeros((m, m))
        for ci, c in enumerate(present):
            cell = float(side_m[members[c]].max()) + gap_m
            grid = grid_offsets(len(members[c]), cell)
            slots[c] = []
            for k in range(m):
                ct, st = np.cos(thetas[k]), np.sin(thetas[k])
                xy = centres[k] + grid @ np.array([[ct, st], [-st, ct]])
                slots[c].append(xy)
                sub = np.linalg.norm(box_xy[members[c]][:, None] - xy[None], axis=-1)
                r_, c_ = linear_sum_assignment(sub)
                cost[ci, k] = sub[r_, c_].sum()
        rows, cols = linear_sum_assignment(cost)
        xy_out = np.zeros((n, 2))
        ang_out = np.zeros(n)
        for ci, k in zip(rows, cols, strict=True):
            c = present[ci]
            idx = members[c]
            slot_xy = slots[c][k]
            assign = _assign(box_xy[idx], slot_xy)
            xy_out[idx] = slot_xy[assign]
            ang_out[idx] = thetas[k]
        if corner_radius(xy_out, ang_out, side_m).max() > arena.radius_m - margin:
            continue
        # Clusters of different colours at least two box sides apart.
        far_enough = True
        for a in range(len(present)):
            for b in range(a + 1, len(present)):
                ia, ib = members[present[a]], members[present[b]]
                g = square_gap(
                    xy_out[ia][:, None], ang_out[ia][:, None], side_m[ia][:, None],
                    xy_out[ib][None], ang_out[ib][None], side_m[ib][None],
                )
                far_enough &= bool(g.min() >= 2.0 * s_max)
        if not far_enough:
            continue
        return Targets("to-groups", xy_out, equivalent_angle(box_angle, ang_out))
    raise LayoutError("could not place separated colour groups inside the arena")


def goal_targets(
    label: str,
    rng: np.random.Generator,
    arena: Arena,
    box_xy: np.ndarray,
    box_angle: np.ndarray,
    side_m: np.ndarray,
    colors: list[str],
    gap_m: float,
    group_gap_m: float,
) -> Targets:
    """Target poses for goal `label` (one of LABELS), boxes matched to slots by distance; slots `gap_m`
    apart, a colour group's neighbours `group_gap_m` apart."""
    if label == "to-line":
        return line_targets(rng, arena, box_xy, box_angle, side_m, gap_m)
    if label == "to-wall":
        return wall_targets(rng, arena, box_xy, box_angle, side_m, gap_m)
    if label == "to-groups":
        return group_targets(rng, arena, box_xy, box_angle, side_m, colors, group_gap_m)
    raise ValueError(f"unknown goal {label!r}; expected one of {LABELS}")
