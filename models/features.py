"""Intent features: one observation vector from the boxes' states and the pushed-box list.

The study's features (Section III.C) plus an in-progress block:

- S (simple, 5): f1 mean perpendicular distance of all boxes to their total-least-squares line,
  f2 mean distance of all boxes to the wall, f3 mean distance to the colour's centroid (red, green, blue).
- D (delta, 5): each simple feature now minus its value `delta_w_s` seconds ago.
- I (indicator, binary): f4 a connected same-colour cluster of >= k boxes (k = 2..max_boxes_per_color,
  per colour), f5 / f6 the p-th last pushed box ended near the wall / near a like-coloured box
  (p = 1..last_pushes, 1 = most recent, B_p in the study), f7 the last b pushes' end positions lie
  on a line (b = 3..last_pushes). A box pushed in strokes is one push here (`join_strokes`).
- P (present): what the person is doing now (the moving box's heading against each goal, how much
  closer the current push brought it to each goal) and how far each goal has progressed.
- E (goal evidence, `models.goal_evidence`): which finished configuration the person just left (the
  new goal is never that one), what the latest push did (kept between pushes), and how consistent
  the boxes placed since then are with each goal.
- G (push gains, `models.push_gains`): how much of each goal's distance the latest and the recent
  pushes removed per distance pushed (toward the wall, a like box, a line with the boxes pushed
  before, a box of another colour): free of the arena's, the boxes' and the strokes' sizes.

Every distance is in arena radii (`_r`), so one model serves arenas of any size. Box positions
are box centres in the world frame (origin at the arena centre).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from itertools import chain
from operator import mul
from types import MappingProxyType

import numpy as np

from models.goal_evidence import EVIDENCE_NAMES, GROUP_SEPARATION, GoalEvidence, Thresholds
from models.push_gains import GAIN_NAMES, PushGains
from models.strokes import StrokeJoiner
from pipeline.errors import ConfigError
from pipeline.records import COLORS, NS_PER_S, ActivePush, Observation, PushEvent, SceneSnapshot

FEATURES_VERSION = 3

COLOR_INDEX: Mapping[str, int] = MappingProxyType({c: i for i, c in enumerate(COLORS)})

BLOCKS: tuple[str, ...] = ("S", "D", "I", "P", "E", "G")

FEATURE_SETS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        # The study's sets.
        "S": ("S",),
        "D": ("D",),
        "S+D": ("S", "D"),
        "S+D+I": ("S", "D", "I"),
        "D+I": ("D", "I"),
        # Beyond the study: the in-progress block alone and combined.
        "S+I": ("S", "I"),
        "P": ("P",),
        "S+D+P": ("S", "D", "P"),
        "D+I+P": ("D", "I", "P"),
        "S+D+I+P": ("S", "D", "I", "P"),
        # With the goal-evidence block.
        "S+E": ("S", "E"),
        "S+D+E": ("S", "D", "E"),
        "S+D+I+E": ("S", "D", "I", "E"),
        "S+D+P+E": ("S", "D", "P", "E"),
        "S+D+I+P+E": ("S", "D", "I", "P", "E"),
        # With the push-gain block.
        "S+D+E+G": ("S", "D", "E", "G"),
        "S+D+I+P+E+G": ("S", "D", "I", "P", "E", "G"),
    }
)

SIMPLE_NAMES: tuple[str, ...] = (
    "f1_line_err_r",
    "f2_wall_dist_r",
    *(f"f3_centroid_dist_r_{c}" for c in COLORS),
)

PROGRESS_NAMES: tuple[str, ...] = (
    # The moving box (all zero when no box moves).
    "p_moving",
    "p_cos_wall",  # heading . outward radial
    "p_cos_like",  # heading . direction to the nearest like-coloured box
    "p_cos_like_centroid",  # heading . direction to the like-coloured boxes' centroid
    "p_cos_unlike",  # heading . direction to the nearest box of another colour
    "p_cos_line",  # heading . direction toward the line through the other boxes
    "p_wall_dist_r",
    "p_like_dist_r",  # 2 (an arena diameter) when there is no like-coloured box
    "p_line_dist_r",
    "p_gain_wall_r",  # reduction of each distance since the push started
    "p_gain_like_r",
    "p_gain_line_r",
    # Goal progress over all boxes.
    "g_frac_wall",  # fraction of boxes within eps_wall of the wall
    "g_frac_like",  # fraction with a like-coloured box within eps_group
    "g_frac_line",  # fraction within eps_line of the line through all boxes
    "g_like_pairs",  # close (<= eps_group) same-colour pairs per box
    "g_mixed_pairs",  # close pairs of different colours per box
    "g_push_collinearity",  # minor/major spread of the recent push ends: 0 a line, 1 a blob
    "g_push_extent_r",  # length of the recent push ends along their line
)

# Box sides are 5-9% of the arena diameter, i.e. 0.10-0.18 arena radii. Touching boxes have
# centres one side apart (0.10-0.18 r), or up to ~1.4 sides when touching corner to corner
# (0.14-0.25 r).
# eps_group_sides 1.3: boxes pushed face to face have centres 1.0-1.1 sides apart; 1.3 sides admits
#   them with a quarter side of placing slack and leaves out boxes merely in the same part of the
#   arena. Used whenever the box side is known (measured in the video, or the simulator's): a
#   threshold in arena radii cannot fit both small and large boxes. On simulated trials (LOOCV over
#   four datasets not used for any reported figure) it raised on-line accuracy 0.847 -> 0.873 and
#   cut TTCC 38.8 -> 34.2 observations against 0.30 r, and also helped on trials of only the
#   largest boxes (0.77 -> 0.79, 38.7 -> 30.7) and only the smallest (44.5 -> 35.6). 1.5 and 1.7
#   sides, the other values tried, gave 0.857 / 35.3 and 0.848 / 37.9.
# eps_group_r 0.30: the fallback when the box side is unknown: the largest boxes touching
#   diagonally (0.25 r) plus ~0.05 r of placing slack.
# eps_wall_r 0.15: a box resting on the wall has its centre half a side (0.05-0.09 r) in, up to
#   0.7 side (0.13 r) when turned 45 degrees, plus a little slack.
# eps_line_r 0.09: half the largest side, so the line still passes through every box it admits.
# eps_wall_sides 0.8, eps_line_sides 0.5: the same reasoning in box sides, for boxes larger than 9 %
#   when the side is known; the thresholds are at least that many sides. For boxes up to 9 % of the
#   diameter (0.18 r: 0.8 side = 0.144 r, 0.5 side = 0.09 r) they are eps_wall_r and eps_line_r as
#   before. A 13 % box turned 45 degrees against the wall has its centre 0.18 r in, past eps_wall_r:
#   a to-wall layout of such boxes was complete only with every box square to the wall. On six
#   simulated scenes of six boxes of 12.5-13.5 % (the shipped model, true positions) on-line
#   accuracy 0.597 -> 0.748, mean TTCC 46.2 -> 24.9.
# loose_group_factor 1.4, loose_group_separation 3: people who leave gaps in their groups (centres
#   1.5 sides apart and more) fail the 1.3-side test in every box, so their groups were never seen;
#   links up to 1.4 x eps_group (1.8 sides) count when the nearest other colour is three times as far
#   as the like neighbour. Finished groups are set apart (other colours 3-8 sides away), while on a
#   line or along the wall the nearest other colour is usually the next slot. Not every finished
#   group passes: of 87 finished to-groups goals of the third renderer's person, 5 had a loosely
#   linked box at a ratio of 2.34-2.93. 2.5, tried, completes 4 of them and gained on that person,
#   but lengthened the leave-one-out's mean TTCC on this project's own person (23.3 -> 27.6
#   observations); see the README. Trained with people drawn to leave such gaps
#   (`models.training`); see the README for what it changed.
# even_group_separation 2.5, even_group_spread 1.25: a person who leaves gaps leaves them alike (the
#   fifth person's finished groups: like neighbours 1.4-1.8 sides apart, other colours 2.4-3.9 times
#   as far; 22 of its 26 were not seen complete at 3), while a box still on its way into a tight
#   group (like neighbours ~1.05 sides) sits past 1.3 sides, over 1.25 times the group's spacing. So
#   the loose ratio is 2.5 in a layout whose nearest like boxes all lie within 1.25 times their
#   median, and 3 otherwise. 2.5 everywhere lengthened the leave-one-out's TTCC (19.8 -> 24.6 at
#   w = 8 s); see the README (Groups with even gaps).
DEFAULT_EPS_GROUP_R = 0.30
DEFAULT_EPS_GROUP_SIDES = 1.3
DEFAULT_EPS_WALL_R = 0.15
DEFAULT_EPS_LINE_R = 0.09
DEFAULT_EPS_WALL_SIDES = 0.8
DEFAULT_EPS_LINE_SIDES = 0.5
DEFAULT_LOOSE_GROUP_FACTOR = 1.4
DEFAULT_LOOSE_GROUP_SEPARATION = 3.0
DEFAULT_EVEN_GROUP_SEPARATION = 2.5
DEFAULT_EVEN_GROUP_SPREAD = 1.25

# A heading needs a direction: below this speed (arena radii per second) the displacement
# since the push started is used instead of the velocity.
_MIN_SPEED_R_PER_S = 1e-6
_TINY = 1e-12
_NO_BOX_DIST_R = 2.0  # an arena diameter: farther than any two boxes can be


@dataclass(frozen=True, slots=True)
class FeatureParams:
    """How the intent features are computed (distances in arena radii)."""

    # S+D+E at w = 8 s, chosen when the sweep (LOOCV 9x9) put it first: 29.1 observations at accuracy 0.879,
    # against 32.3 / 0.871 for S+E. With the grouping threshold in box sides it reads 24.5 / 0.890 and the
    # sweep's lowest is w = 15 s (24.1 / 0.880), within the spread; S+E 24.9 / 0.876. Short windows
    # (w = 0.5 s) won on simulated positions but follow the tracker's jitter on video.
    # S+D+E+G (the push gains added): restricted leave-one-out (piecewise on-line, w = 8 s) 0.888 / 23.3
    # -> 0.904 / 20.7 observations against S+D+E; see the README for the other persons.
    feature_set: str = "S+D+E+G"
    rate_hz: float = 2.0  # observation rate
    delta_w_s: float = 8.0  # delta window; 0 disables the D block
    eps_group_r: float = DEFAULT_EPS_GROUP_R  # used when the box side is unknown
    eps_group_sides: float = DEFAULT_EPS_GROUP_SIDES  # eps_group in box sides when it is known; 0: always eps_group_r
    eps_wall_r: float = DEFAULT_EPS_WALL_R  # at least eps_wall_sides box sides when the side is known
    eps_line_r: float = DEFAULT_EPS_LINE_R  # at least eps_line_sides box sides when the side is known
    eps_wall_sides: float = DEFAULT_EPS_WALL_SIDES  # 0: always eps_wall_r
    eps_line_sides: float = DEFAULT_EPS_LINE_SIDES  # 0: always eps_line_r
    loose_group_factor: float = DEFAULT_LOOSE_GROUP_FACTOR  # loose grouping link, x eps_group; 1: off
    loose_group_separation: float = DEFAULT_LOOSE_GROUP_SEPARATION  # a loose link needs other colours this x farther
    even_group_separation: float = DEFAULT_EVEN_GROUP_SEPARATION  # ... this x in an evenly spaced layout; 0: off
    even_group_spread: float = DEFAULT_EVEN_GROUP_SPREAD  # even: every nearest like box within this x the median
    max_boxes_per_color: int = 5  # f4 cluster sizes k = 2..this, fixed vector length
    last_pushes: int = 4  # f5/f6 for the last this-many pushes, f7 for the last 3..this
    join_strokes: bool = True  # I, P, G read one box's consecutive pushes as one move; false: every push
    fade_done: bool = True  # e_done_*, e_gone_* x the share of boxes not pushed since that completion

    def __post_init__(self) -> None:
        if self.feature_set not in FEATURE_SETS:
            raise ConfigError(f"features.feature_set must be one of {list(FEATURE_SETS)}, got {self.feature_set!r}")
        if not 0.1 <= self.rate_hz <= 30.0:
            raise ConfigError(f"features.rate_hz must be in [0.1, 30], got {self.rate_hz}")
        if not 0.0 <= self.delta_w_s <= 600.0:
            raise ConfigError(f"features.delta_w_s must be in [0, 600] seconds, got {self.delta_w_s}")
        for key in ("eps_group_r", "eps_wall_r", "eps_line_r"):
            value = getattr(self, key)
            if not 0.0 < value <= 2.0:
                raise ConfigError(f"features.{key} must be in (0, 2] arena radii, got {value}")
        if not (self.eps_group_sides == 0.0 or 1.0 <= self.eps_group_sides <= 10.0):
            raise ConfigError(
                f"features.eps_group_sides must be 0 (off) or in [1, 10] box sides, got {self.eps_group_sides}"
            )
        if not 1.0 <= self.loose_group_factor <= 5.0:
            raise ConfigError(
                f"features.loose_group_factor must be in [1, 5] (1: off), got {self.loose_group_factor}"
            )
        if not GROUP_SEPARATION <= self.loose_group_separation <= 20.0:
            raise ConfigError(
                f"features.loose_group_separation must be in [{GROUP_SEPARATION}, 20], "
                f"got {self.loose_group_separation}"
            )
        even = self.even_group_separation
        if not (even == 0.0 or GROUP_SEPARATION <= even <= self.loose_group_separation):
            raise ConfigError(
                "features.even_group_separation must be 0 (off) or in "
                f"[{GROUP_SEPARATION}, loose_group_separation = {self.loose_group_separation}], "
                f"got {self.even_group_separation}"
            )
        if not 1.0 <= self.even_group_spread <= 3.0:
            raise ConfigError(f"features.even_group_spread must be in [1, 3], got {self.even_group_spread}")
        for key in ("eps_wall_sides", "eps_line_sides"):
            value = getattr(self, key)
            if not 0.0 <= value <= 5.0:
                raise ConfigError(f"features.{key} must be 0 (off) or in (0, 5] box sides, got {value}")
        for key in ("max_boxes_per_color", "last_pushes"):
            if isinstance(getattr(self, key), bool) or not isinstance(getattr(self, key), int):
                raise ConfigError(f"features.{key} must be an integer, got {getattr(self, key)!r}")
        if not 2 <= self.max_boxes_per_color <= 32:
            raise ConfigError(f"features.max_boxes_per_color must be in [2, 32], got {self.max_boxes_per_color}")
        if not 3 <= self.last_pushes <= 16:
            raise ConfigError(f"features.last_pushes must be in [3, 16], got {self.last_pushes}")
        for key in ("join_strokes", "fade_done"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"features.{key} must be true or false, got {getattr(self, key)!r}")
        if self.delta_w_s == 0.0 and FEATURE_SETS[self.feature_set] == ("D",):
            raise ConfigError("features.delta_w_s must be > 0 for feature_set 'D' (0 disables the D block)")

    def for_box_side(self, box_side_m: float | None, arena_radius_m: float) -> FeatureParams:
        """These parameters sized for boxes of `box_side_m`: eps_group_r set to `eps_group_sides` sides,
        eps_wall_r and eps_line_r raised to `eps_wall_sides` / `eps_line_sides` sides where those are
        larger (in arena radii, capped to the valid range; an option at 0 is off). Unchanged when the
        side is unknown."""
        if box_side_m is None or not (math.isfinite(box_side_m) and box_side_m > 0):
            return self
        side_r = box_side_m / arena_radius_m
        changes = {}
        if self.eps_group_sides > 0.0:
            changes["eps_group_r"] = min(max(self.eps_group_sides * side_r, 1e-3), 2.0)
        if self.eps_wall_sides * side_r > self.eps_wall_r:
            changes["eps_wall_r"] = min(self.eps_wall_sides * side_r, 2.0)
        if self.eps_line_sides * side_r > self.eps_line_r:
            changes["eps_line_r"] = min(self.eps_line_sides * side_r, 2.0)
        return replace(self, **changes) if changes else self

    @property
    def blocks(self) -> tuple[str, ...]:
        """The blocks actually computed, in vector order (D is dropped when delta_w_s == 0)."""
        return tuple(b for b in FEATURE_SETS[self.feature_set] if b != "D" or self.delta_w_s > 0.0)

    @property
    def period_ns(self) -> int:
        return int(round(NS_PER_S / self.rate_hz))


def indicator_names(params: FeatureParams) -> list[str]:
    ks = range(2, params.max_boxes_per_color + 1)
    names = [f"f4_group_{c}_k{k}" for c in COLORS for k in ks]
    names += [f"f5_wall_last{p}" for p in range(1, params.last_pushes + 1)]
    names += [f"f6_group_last{p}" for p in range(1, params.last_pushes + 1)]
    names += [f"f7_line_last{b}" for b in range(3, params.last_pushes + 1)]
    return names


def feature_names(params: FeatureParams, feature_set: str | None = None) -> list[str]:
    """Names of the vector's entries, in order, for `feature_set` (default: the params' set)."""
    if feature_set is not None and feature_set != params.feature_set:
        if feature_set not in FEATURE_SETS:
            raise ConfigError(f"features.feature_set must be one of {list(FEATURE_SETS)}, got {feature_set!r}")
        params = FeatureParams(**{**_params_dict(params), "feature_set": feature_set})
    block_names = {
        "S": list(SIMPLE_NAMES),
        "D": [f"d_{n}" for n in SIMPLE_NAMES],
        "I": indicator_names(params),
        "P": list(PROGRESS_NAMES),
        "E": list(EVIDENCE_NAMES),
        "G": list(GAIN_NAMES),
    }
    return [n for b in params.blocks for n in block_names[b]]


def _params_dict(params: FeatureParams) -> dict:
    return {k: getattr(params, k) for k in FeatureParams.__slots__}


def params_from_config(config: Mapping) -> FeatureParams:
    """Rebuild the parameters stored with a model by `FeatureExtractor.config()`; checks version and names."""
    version = config.get("version")
    if version != FEATURES_VERSION:
        raise ConfigError(f"features.version {version!r} is not supported (expected {FEATURES_VERSION})")
    try:
        params = FeatureParams(**{k: config[k] for k in FeatureParams.__slots__ if k in config})
    except TypeError as exc:
        raise ConfigError(f"features: {exc}") from None
    names = config.get("names")
    if names is not None and list(names) != feature_names(params):
        raise ConfigError("features.names do not match the features these parameters compute")
    return params


# --- geometry helpers ------------------------------------------------------------------------------
# N is about a dozen boxes: list comprehensions over plain floats cost less than a chain of tiny
# numpy calls (each ~1 us). What several features need is computed once per step and shared:
# one line fit (f1, g_frac_line), one list of wall distances (f2, g_frac_wall), one sweep for
# close pairs (f4, g_frac_like, g_like_pairs, g_mixed_pairs). Quantities of the finished pushes
# alone (f5, f7, the push-end shape) are computed once per new push, not once per step.

NCOL = len(COLORS)


def color_indices(colors: Sequence[str]) -> np.ndarray:
    """Colour names -> (N,) int indices into COLORS; an unknown colour raises ValueError."""
    try:
        return np.array([COLOR_INDEX[c] for c in colors], dtype=np.intp)
    except KeyError as exc:
        raise ValueError(f"unknown box colour {exc.args[0]!r} (expected one of {COLORS})") from None


def _color_groups(cs: Sequence[int]) -> list[list[int]]:
    """(N,) colour indices -> per colour (NCOL lists) the box indices of that colour, ascending."""
    groups: list[list[int]] = [[] for _ in range(NCOL)]
    for i, c in enumerate(cs):
        groups[c].append(i)
    return groups


def _tls(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float, float, float, list[float], list[float]]:
    """Points (N >= 1) -> their total-least-squares line and centred coordinates.

    Returns (mean x, mean y, unit normal x, unit normal y, x - mean x (N,), y - mean y (N,)).
    The line runs along the principal axis of the scatter matrix S, at angle
    theta = atan2(2 Sxy, Sxx - Syy) / 2; it is orientation free (vertical lines are fine) and a
    degenerate cloud (one point, all points equal) gets an arbitrary but finite normal. The
    moments are taken about the mean (two passes) so that a tight cloud far from the origin
    keeps its shape.
    """
    mx, my, sxx, syy, sxy, dxs, dys = _scatter(xs, ys)
    nx, ny = _normal(sxx, syy, sxy)
    return mx, my, nx, ny, dxs, dys


def _scatter(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float, float, float, float, list, list]:
    """Points (N >= 1) -> (mean x, mean y, Sxx, Syy, Sxy, x - mean x (N,), y - mean y (N,)), moments about the mean."""
    n = len(xs)
    mx = sum(xs) / n
    my = sum(ys) / n
    dxs = [x - mx for x in xs]
    dys = [y - my for y in ys]
    return mx, my, sum(map(mul, dxs, dxs)), sum(map(mul, dys, dys)), sum(map(mul, dxs, dys)), dxs, dys


def _normal(sxx: float, syy: float, sxy: float) -> tuple[float, float]:
    """Scatter matrix entries -> unit normal of its principal axis, theta = atan2(2 Sxy, Sxx - Syy) / 2."""
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return -math.sin(theta), math.cos(theta)


# Relative eigen-gap below which `_line_without` refits instead of updating (see there).
_MIN_UPDATE_GAP = 0.01


def _line_without(
    xs: Sequence[float], ys: Sequence[float], k: int, fit: tuple[float, float, float, float, float]
) -> tuple[float, float, float, float]:
    """Total-least-squares line of all N >= 3 points but the k-th -> (centroid x, y, unit normal x, y).

    fit: (mean x, mean y, Sxx, Syy, Sxy) of all N points. Removing point p from N points with mean
    m and scatter S leaves mean m - (p - m) / (N - 1) and scatter S - N / (N - 1) (p - m)(p - m)^T.
    The update's rounding error is a few ulps of trace(S); it is used only when the remaining
    scatter's eigen-gap is at least _MIN_UPDATE_GAP trace(S), so the normal turns by under 1e-13
    rad. A nearly isotropic or degenerate remainder is refitted from its points.
    """
    mx, my, sxx, syy, sxy = fit
    n = len(xs)
    ex = xs[k] - mx
    ey = ys[k] - my
    w = n / (n - 1)
    sxx_o = sxx - w * ex * ex
    syy_o = syy - w * ey * ey
    sxy_o = sxy - w * ex * ey
    if math.hypot(sxx_o - syy_o, 2.0 * sxy_o) > _MIN_UPDATE_GAP * (sxx + syy):
        nx, ny = _normal(sxx_o, syy_o, sxy_o)
        return mx - ex / (n - 1), my - ey / (n - 1), nx, ny
    cx, cy, nx, ny, _, _ = _tls(xs[:k] + xs[k + 1 :], ys[:k] + ys[k + 1 :])
    return cx, cy, nx, ny


def _tls_residual_list(xs: Sequence[float], ys: Sequence[float]) -> list[float]:
    """Points (N) -> (N) perpendicular distances to their total-least-squares line (all 0 for N <= 2)."""
    if len(xs) <= 2:
        return [0.0] * len(xs)
    _, _, nx, ny, dxs, dys = _tls(xs, ys)
    return [abs(dx * nx + dy * ny) for dx, dy in zip(dxs, dys, strict=True)]


def tls_residuals(xy: np.ndarray) -> np.ndarray:
    """(N,2) points -> (N,) perpendicular distances to their total-least-squares line (0 for N <= 2)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return np.array(_tls_residual_list(xy[:, 0].tolist(), xy[:, 1].tolist()))


def _unit(dx: float, dy: float) -> tuple[float, float]:
    norm = math.hypot(dx, dy)
    return (dx / norm, dy / norm) if norm > _TINY else (0.0, 0.0)


def _close_pairs(
    xs: Sequence[float], ys: Sequence[float], cs: Sequence[int], eps_r: float
) -> tuple[list[tuple[int, int]], int]:
    """Box pairs with centres within eps_r (dx^2 + dy^2 <= eps_r^2).

    xs, ys (N,) arena radii, cs (N,) colour indices -> (same-colour pairs as (i, j) index tuples,
    number of close pairs of different colours). A sweep along x: with the boxes sorted by x, the
    boxes after i can only be close to it while dx^2 <= eps_r^2, so each scan stops at the first
    box beyond that; about N log N + (close-in-x pairs) work instead of N^2.
    """
    e2 = eps_r * eps_r
    order = sorted(range(len(xs)), key=xs.__getitem__)
    like: list[tuple[int, int]] = []
    n_mixed = 0
    for a, i in enumerate(order, start=1):
        xi = xs[i]
        yi = ys[i]
        ci = cs[i]
        for j in order[a:]:
            dx = xs[j] - xi
            dxx = dx * dx
            if dxx > e2:  # rounding is monotone, so dxx + dy^2 > e2 as well: stop here
                break
            dy = ys[j] - yi
            if dxx + dy * dy <= e2:
                if cs[j] == ci:
                    like.append((i, j))
                else:
                    n_mixed += 1
    return like, n_mixed


def _largest_clusters(like_pairs: Sequence[tuple[int, int]], cs: Sequence[int]) -> list[int]:
    """Largest single-linkage cluster per colour (NCOL,), from the close same-colour pairs.

    Each paired box maps to the member list of its cluster; a pair joining two clusters moves the
    smaller list into the larger. A colour with any box has a cluster of at least 1.
    """
    largest = [0] * NCOL
    for c in cs:
        largest[c] = 1
    cluster: dict[int, list[int]] = {}
    for i, j in like_pairs:
        a = cluster.get(i)
        b = cluster.get(j)
        if a is None and b is None:
            cluster[i] = cluster[j] = [i, j]
        elif a is None:
            b.append(i)
            cluster[i] = b
        elif b is None:
            a.append(j)
            cluster[j] = a
        elif a is not b:
            if len(a) < len(b):
                a, b = b, a
            a += b
            for k in b:
                cluster[k] = a
    for members in cluster.values():
        c = cs[members[0]]
        if len(members) > largest[c]:
            largest[c] = len(members)
    return largest


# --- the feature blocks --------------------------------------------------------------------------


def _box_pass(
    xs: Sequence[float], ys: Sequence[float], groups: Sequence[Sequence[int]]
) -> tuple[list[float], list[float], list[float], tuple[float, float, float, float, float] | None]:
    """One pass over the boxes -> (simple features (5), TLS residuals (N), wall distances (N), fit), arena radii.

    xs, ys (N,) arena radii, groups (NCOL,) each colour's box indices, ascending. fit is
    (mean x, mean y, Sxx, Syy, Sxy) of all boxes' line for N >= 3, else None.
    """
    n = len(xs)
    if n == 0:
        return [0.0] * (2 + NCOL), [], [], None
    hypot = math.hypot
    fit = None
    if n <= 2:
        resid = [0.0] * n
    else:
        mx, my, sxx, syy, sxy, dxs, dys = _scatter(xs, ys)
        nx, ny = _normal(sxx, syy, sxy)
        resid = [abs(dx * nx + dy * ny) for dx, dy in zip(dxs, dys, strict=True)]
        fit = (mx, my, sxx, syy, sxy)
    wall = [1.0 - h if h < 1.0 else 0.0 for h in map(hypot, xs, ys)]  # max(1 - |p|, 0)
    simple = [sum(resid) / n, sum(wall) / n]
    # f3: each colour's centroid, then the mean distance of its boxes to it (0 for 0 or 1 boxes).
    for members in groups:
        k = len(members)
        if k <= 1:
            simple.append(0.0)
            continue
        sx = sy = 0.0
        for i in members:
            sx += xs[i]
            sy += ys[i]
        cx, cy = sx / k, sy / k
        spread = 0.0
        for i in members:
            spread += hypot(xs[i] - cx, ys[i] - cy)
        simple.append(spread / k)
    return simple, resid, wall, fit


def simple_features(xy_r: np.ndarray, color_idx: np.ndarray) -> np.ndarray:
    """(N,2) positions in arena radii, (N,) colour indices -> (5,) [f1, f2, f3 red, f3 green, f3 blue].

    f1 mean perpendicular distance to the total-least-squares line (0 for N <= 2), f2 mean of
    max(1 - |p|, 0), f3 per colour the mean distance to that colour's centroid (0 for 0 or 1 boxes).
    """
    xy_r = np.asarray(xy_r, dtype=float).reshape(-1, 2)
    cs = np.asarray(color_idx, dtype=np.intp).reshape(-1).tolist()
    return np.array(_box_pass(xy_r[:, 0].tolist(), xy_r[:, 1].tolist(), _color_groups(cs))[0])


@dataclass(frozen=True, slots=True)
class _Ends:
    """The last pushes (at most `last_pushes`), MOST RECENT FIRST, in arena radii, and what they alone decide.

    A finished push never changes, so everything here is computed once per new push.
    """

    xs: list[float]
    ys: list[float]
    cs: list[int]
    ids: list[int]
    at_wall: list[float]  # f5 for p = 1..last_pushes (0 for missing pushes)
    on_line: list[float]  # f7 for b = 3..last_pushes
    collinearity: float  # g_push_collinearity
    extent_r: float  # g_push_extent_r


def _ends(xs: list[float], ys: list[float], cs: list[int], ids: list[int], params: FeatureParams) -> _Ends:
    """End positions (P <= last_pushes, most recent first, arena radii), colours, track ids -> `_Ends`."""
    last = params.last_pushes
    n_e = len(xs)
    at_wall = [float(1.0 - math.hypot(x, y) <= params.eps_wall_r) for x, y in zip(xs, ys, strict=True)]
    at_wall += [0.0] * (last - n_e)
    # f7: the last b end positions within eps_line of their total-least-squares line.
    on_line = [
        float(n_e >= b and max(_tls_residual_list(xs[:b], ys[:b])) <= params.eps_line_r) for b in range(3, last + 1)
    ]
    # Shape of the end points: spread across (minor) against along (major) their line.
    collinearity = 1.0
    extent = 0.0
    if n_e >= 2:
        _, _, nx, ny, dxs, dys = _tls(xs, ys)
        along = [dx * ny - dy * nx for dx, dy in zip(dxs, dys, strict=True)]
        major = sum(a * a for a in along)
        extent = max(along) - min(along)
        if n_e >= 3 and major > _TINY:
            minor = sum((dx * nx + dy * ny) ** 2 for dx, dy in zip(dxs, dys, strict=True))
            collinearity = math.sqrt(minor / major)
    return _Ends(xs, ys, cs, ids, at_wall, on_line, collinearity, extent)


def _ends_from_arrays(end_r: np.ndarray, color_idx: np.ndarray, ids: np.ndarray, params: FeatureParams) -> _Ends:
    """(P,2) end positions (arena radii), (P,) colours, (P,) track ids, OLDEST first -> `_Ends`."""
    last = params.last_pushes
    end_r = np.asarray(end_r, dtype=float).reshape(-1, 2)[::-1][:last]
    return _ends(
        end_r[:, 0].tolist(),
        end_r[:, 1].tolist(),
        np.asarray(color_idx, dtype=np.intp).reshape(-1)[::-1][:last].tolist(),
        np.asarray(ids).reshape(-1)[::-1][:last].tolist(),
        params,
    )


def _ends_from_pushes(pushes: Sequence[PushEvent], scale: float, params: FeatureParams) -> _Ends:
    """Finished pushes (oldest first, metres), scale (arena radii per metre) -> `_Ends`."""
    recent = pushes[::-1][: params.last_pushes]
    return _ends(
        [e.end_xy_m[0] * scale for e in recent],
        [e.end_xy_m[1] * scale for e in recent],
        [COLOR_INDEX[e.color] for e in recent],
        [e.track_id for e in recent],
        params,
    )


def _indicators(
    xs: Sequence[float],
    ys: Sequence[float],
    ids: Sequence[int],
    groups: Sequence[Sequence[int]],
    largest: Sequence[int],
    ends: _Ends,
    params: FeatureParams,
) -> list[float]:
    """The I block as a list: f4 from the per-colour largest clusters, f5/f7 from `ends`, f6 here."""
    # f4 for one colour is a row of ones for k <= its largest cluster, then zeros.
    max_k = params.max_boxes_per_color
    out: list[float] = []
    for size in largest:
        ones = min(max(size - 1, 0), max_k - 1)
        out += [1.0] * ones
        out += [0.0] * (max_k - 1 - ones)
    out += ends.at_wall
    # f6: end position within eps_group of another box of its colour, at the others' current positions.
    eps_g = params.eps_group_r
    hypot = math.hypot
    for ex, ey, ec, eid in zip(ends.xs, ends.ys, ends.cs, ends.ids, strict=True):
        hit = 0.0
        for i in groups[ec]:
            if ids[i] != eid and hypot(xs[i] - ex, ys[i] - ey) <= eps_g:
                hit = 1.0
                break
        out.append(hit)
    out += [0.0] * (params.last_pushes - len(ends.xs))
    out += ends.on_line
    return out


def indicator_features(
    xy_r: np.ndarray,
    color_idx: np.ndarray,
    track_ids: np.ndarray,
    push_end_r: np.ndarray,
    push_color_idx: np.ndarray,
    push_track_ids: np.ndarray,
    params: FeatureParams,
) -> np.ndarray:
    """The study's binary indicators f4..f7 as 0.0/1.0.

    xy_r (N,2) current box positions (arena radii), color_idx (N,), track_ids (N,);
    push_end_r (P,2), push_color_idx (P,), push_track_ids (P,): finished pushes, OLDEST first.
    Returns (len(indicator_names(params)),): f4 colour-major over k = 2..max_boxes_per_color, then
    f5 and f6 for p = 1..last_pushes (most recent first; missing pushes 0), then f7 for b = 3..last_pushes.
    """
    xy_r = np.asarray(xy_r, dtype=float).reshape(-1, 2)
    xs = xy_r[:, 0].tolist()
    ys = xy_r[:, 1].tolist()
    cs = np.asarray(color_idx, dtype=np.intp).reshape(-1).tolist()
    like, _ = _close_pairs(xs, ys, cs, params.eps_group_r)
    ends = _ends_from_arrays(push_end_r, push_color_idx, push_track_ids, params)
    ids = np.asarray(track_ids).reshape(-1).tolist()
    return np.array(_indicators(xs, ys, ids, _color_groups(cs), _largest_clusters(like, cs), ends, params))


def _progress(
    xs: Sequence[float],
    ys: Sequence[float],
    cs: Sequence[int],
    resid: Sequence[float],
    wall: Sequence[float],
    fit: tuple[float, float, float, float, float] | None,
    like_pairs: Sequence[tuple[int, int]],
    n_mixed: int,
    moving: int,
    v: tuple[float, float],
    start: tuple[float, float],
    ends: _Ends,
    params: FeatureParams,
) -> list[float]:
    """The P block as a list (PROGRESS_NAMES order), from the step's shared per-box quantities."""
    n = len(xs)
    out = [0.0] * len(PROGRESS_NAMES)

    # Goal progress over all boxes. wall = max(1 - |p|, 0) <= eps_wall iff 1 - |p| <= eps_wall (eps > 0).
    if n > 0:
        eps_w = params.eps_wall_r
        out[12] = sum([1 for w in wall if w <= eps_w]) / n
        out[13] = len(set(chain.from_iterable(like_pairs))) / n
        if n >= 3:
            eps_l = params.eps_line_r
            out[14] = sum([1 for r in resid if r <= eps_l]) / n
        out[15] = len(like_pairs) / n
        out[16] = n_mixed / n
    out[17] = ends.collinearity
    out[18] = ends.extent_r

    if not 0 <= moving < n:
        return out

    mx, my = xs[moving], ys[moving]
    sx, sy = start
    if math.hypot(v[0], v[1]) > _MIN_SPEED_R_PER_S:
        hx, hy = _unit(v[0], v[1])
    else:
        hx, hy = _unit(mx - sx, my - sy)
    out[0] = 1.0
    ux, uy = _unit(mx, my)
    out[1] = hx * ux + hy * uy
    out[6] = wall[moving]
    out[9] = max(1.0 - math.hypot(sx, sy), 0.0) - out[6]

    # Nearest like / unlike box (the first wins a tie), like boxes' centroid and distance to the start.
    mc = cs[moving]
    hypot = math.hypot
    like_d = unlike_d = like_start_d = math.inf
    like_j = unlike_j = -1
    like_sx = like_sy = 0.0
    n_like = 0
    for i, (x, y, c) in enumerate(zip(xs, ys, cs, strict=True)):
        if i == moving:
            continue
        d = hypot(x - mx, y - my)
        if c == mc:
            n_like += 1
            like_sx += x
            like_sy += y
            if d < like_d:
                like_d, like_j = d, i
            d = hypot(x - sx, y - sy)
            if d < like_start_d:
                like_start_d = d
        elif d < unlike_d:
            unlike_d, unlike_j = d, i
    if like_j >= 0:
        ux, uy = _unit(xs[like_j] - mx, ys[like_j] - my)
        out[2] = hx * ux + hy * uy
        ux, uy = _unit(like_sx / n_like - mx, like_sy / n_like - my)
        out[3] = hx * ux + hy * uy
        out[7] = like_d
        out[10] = like_start_d - like_d
    else:
        out[7] = _NO_BOX_DIST_R
    if unlike_j >= 0:
        ux, uy = _unit(xs[unlike_j] - mx, ys[unlike_j] - my)
        out[4] = hx * ux + hy * uy
    if fit is not None:  # N >= 3: at least two other boxes
        cx, cy, nx, ny = _line_without(xs, ys, moving, fit)
        signed = (mx - cx) * nx + (my - cy) * ny
        if abs(signed) > _TINY:
            out[5] = -math.copysign(1.0, signed) * (hx * nx + hy * ny)
        out[8] = abs(signed)
        out[11] = abs((sx - cx) * nx + (sy - cy) * ny) - out[8]
    return out


def progress_features(
    xy_r: np.ndarray,
    color_idx: np.ndarray,
    moving: int,
    v_r_per_s: np.ndarray,
    start_r: np.ndarray,
    push_end_r: np.ndarray,
    params: FeatureParams,
) -> np.ndarray:
    """The P block, (len(PROGRESS_NAMES),) in that order.

    xy_r (N,2) current positions (arena radii), color_idx (N,); moving: index of the box being
    pushed now, or -1 (then the p_* entries are 0); v_r_per_s (2,) its velocity (arena radii / s;
    below a tiny speed the heading is taken from the displacement since start_r); start_r (2,)
    where its push started; push_end_r (P,2) finished pushes' end positions, oldest first.

    Why this block separates to-groups from to-line (a line also puts boxes close together): a
    grouping push heads for a box of its own colour (p_cos_like high while p_cos_unlike need not
    be), leaves close pairs that are same-coloured (g_like_pairs against g_mixed_pairs), and its
    recent end points form compact blobs rather than a long thin streak (g_push_collinearity with
    g_push_extent_r). A line push heads toward the other boxes' line whatever their colour.
    """
    xy_r = np.asarray(xy_r, dtype=float).reshape(-1, 2)
    xs = xy_r[:, 0].tolist()
    ys = xy_r[:, 1].tolist()
    cs = np.asarray(color_idx, dtype=np.intp).reshape(-1).tolist()
    n_p = len(push_end_r)
    ends = _ends_from_arrays(push_end_r, np.zeros(n_p, dtype=np.intp), np.zeros(n_p, dtype=np.intp), params)
    v = np.asarray(v_r_per_s, dtype=float).reshape(2).tolist()
    s = np.asarray(start_r, dtype=float).reshape(2).tolist()
    groups = _color_groups(cs)
    _, resid, wall, fit = _box_pass(xs, ys, groups)
    like, n_mixed = _close_pairs(xs, ys, cs, params.eps_group_r)
    out = _progress(xs, ys, cs, resid, wall, fit, like, n_mixed, moving, (v[0], v[1]), (s[0], s[1]), ends, params)
    return np.array(out)


# --- the stage ------------------------------------------------------------------------------------


class FeatureExtractor:
    """Turns each SceneSnapshot into an Observation. Call `.step` once per observation time, in order.

    The only state that changes the output is the delta block's history of simple features: a
    time-ordered buffer that keeps just enough entries to reach `delta_w_s` back. A snapshot whose
    time is not after the previous one starts a new history (as after `.reset()`), and so does one
    with another set of track ids: a delta compares the same boxes (a video that starts on a dark
    frame has no boxes at its first observation, and a box found late changes every mean). Two caches
    save work without changing any value: the colour indices of the last track set, and the
    quantities of the last `last_pushes` finished pushes (recomputed when a push is added). With
    `join_strokes` the I, P and G blocks read the snapshot's pushes as moves (`models.strokes`).
    """

    def __init__(self, params: FeatureParams | None = None) -> None:
        self.params = params if params is not None else FeatureParams()
        self.names: list[str] = feature_names(self.params)
        blocks = self.params.blocks
        self._use_s = "S" in blocks
        self._use_d = "D" in blocks
        self._use_i = "I" in blocks
        self._use_p = "P" in blocks
        self._use_e = "E" in blocks
        self._use_g = "G" in blocks
        self._gains = PushGains()
        self._strokes = StrokeJoiner() if self.params.join_strokes else None
        self._evidence = GoalEvidence(
            Thresholds(
                self.params.eps_group_r,
                self.params.eps_wall_r,
                self.params.eps_line_r,
                eps_loose_group_r=self.params.loose_group_factor * self.params.eps_group_r,
                loose_separation=self.params.loose_group_separation,
                even_separation=self.params.even_group_separation,
                even_spread=self.params.even_group_spread,
            ),
            fade_done=self.params.fade_done,
        )
        self._w_ns = int(round(self.params.delta_w_s * NS_PER_S))
        # Bound on memory even if stepped faster than rate_hz: 4x the entries w needs at rate_hz.
        maxlen = 4 * int(math.ceil(self.params.delta_w_s * self.params.rate_hz)) + 4
        self._history: deque[tuple[int, list[float]]] = deque(maxlen=maxlen)
        self.reset()

    def reset(self) -> None:
        self._history.clear()
        self._history_ids: tuple[int, ...] = ()
        self._evidence.reset()
        self._gains.reset()
        if self._strokes is not None:
            self._strokes.reset()
        self._colors_key: tuple[str, ...] | None = None
        self._by_color: tuple[list[int], list[list[int]]] = ([], [])
        self._ends_key: tuple | None = None
        self._ends: _Ends | None = None
        self._pass_key: tuple | None = None
        self._pass: tuple = ()

    def config(self) -> dict:
        """JSON-able feature configuration to store with a model (see `params_from_config`)."""
        return {"version": FEATURES_VERSION, **_params_dict(self.params), "names": list(self.names)}

    def _delta(self, t_ns: int, simple: list[float], track_ids: tuple[int, ...]) -> list[float]:
        hist = self._history
        if hist and (t_ns <= hist[-1][0] or track_ids != self._history_ids):
            hist.clear()
        self._history_ids = track_ids
        hist.append((t_ns, simple))
        cutoff = t_ns - self._w_ns
        # Keep the newest entry at or before t - w at the front; before w of history, the oldest.
        while len(hist) >= 2 and hist[1][0] <= cutoff:
            hist.popleft()
        old = hist[0][1]
        return [a - b for a, b in zip(simple, old, strict=True)]

    def _colors(self, colors: tuple[str, ...]) -> tuple[list[int], list[list[int]]]:
        """Colour indices (N,) and per-colour box indices (NCOL,), recomputed when the colours change."""
        if colors != self._colors_key:
            try:
                cs = [COLOR_INDEX[c] for c in colors]
            except KeyError as exc:
                raise ValueError(f"unknown box colour {exc.args[0]!r} (expected one of {COLORS})") from None
            self._by_color = (cs, _color_groups(cs))
            self._colors_key = colors
        return self._by_color

    def _recent_ends(self, pushes: tuple[PushEvent, ...], scale: float) -> _Ends:
        """The last pushes' `_Ends`, recomputed only when they (or the arena scale) change."""
        key = (scale, pushes[-self.params.last_pushes :])
        if self._ends is None or key != self._ends_key:
            self._ends = _ends_from_pushes(pushes, scale, self.params)
            self._ends_key = key
        return self._ends

    def step(self, snapshot: SceneSnapshot) -> Observation:
        """One observation from one snapshot: values (len(self.names),), finite for any input."""
        p = self.params
        # The E block keeps the detector's pushes: a goal's completion can fall between two pushes
        # of one box (its last push, then the next goal's first), and E dates completions by them.
        detected = snapshot
        if self._strokes is not None:
            snapshot = self._strokes.step(snapshot)
        scale = 1.0 / snapshot.arena_radius_m
        xy = snapshot.xy_m
        if not (isinstance(xy, np.ndarray) and xy.ndim == 2 and xy.shape[1] == 2 and xy.dtype == np.float64):
            xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        xs, ys = (xy * scale).T.tolist()
        cs, groups = self._colors(snapshot.colors)
        ids: Sequence[int] = snapshot.track_ids
        moving = -1
        v = start = (0.0, 0.0)
        if self._use_p and snapshot.active:
            moving, v, start, extra = _moving_box(snapshot, scale)
            if extra is not None:  # the pushed box is not among the tracks: count it as one more box
                x, y, c, track_id = extra
                xs.append(x)
                ys.append(y)
                groups = [g + [moving] if k == c else g for k, g in enumerate(groups)]
                cs = [*cs, c]
                ids = (*ids, track_id)
        values: list[float] = []
        # Between pushes nothing moves: the box pass of the last step still holds.
        pass_key = (xs, ys, cs)
        if pass_key != self._pass_key:
            self._pass_key, self._pass = pass_key, _box_pass(xs, ys, groups)
        simple, resid, wall, fit = self._pass
        if self._use_s:
            values += simple
        if self._use_d:
            values += self._delta(snapshot.t_ns, simple, snapshot.track_ids)
        if self._use_i or self._use_p:
            like, n_mixed = _close_pairs(xs, ys, cs, p.eps_group_r)
            ends = self._recent_ends(snapshot.pushes, scale)
            if self._use_i:
                values += _indicators(xs, ys, ids, groups, _largest_clusters(like, cs), ends, p)
            if self._use_p:
                values += _progress(xs, ys, cs, resid, wall, fit, like, n_mixed, moving, v, start, ends, p)
        if self._use_e:
            # fit: the boxes' scatter, or None; groups: each colour's boxes, the moving extra one included
            values += self._evidence.step(detected, xs, ys, cs, fit, groups)
        if self._use_g:
            values += self._gains.step(snapshot, xs, ys, cs)
        return Observation(t_ns=snapshot.t_ns, values=np.array(values), n_boxes=len(xs))


def _moving_box(
    snapshot: SceneSnapshot, scale: float
) -> tuple[int, tuple[float, float], tuple[float, float], tuple[float, float, int, int] | None]:
    """The fastest active push: (its box index, velocity, push start, extra box), in arena radii.

    An active box missing from the snapshot's boxes gets index N, and extra = (x, y, colour index,
    track id) for the caller to append; otherwise extra is None.
    """
    active = snapshot.active
    best: ActivePush = active[0] if len(active) == 1 else max(active, key=lambda a: a.v_mps[0] ** 2 + a.v_mps[1] ** 2)
    extra = None
    try:
        idx = snapshot.track_ids.index(best.track_id)
    except ValueError:
        idx = len(snapshot.track_ids)
        extra = (best.xy_m[0] * scale, best.xy_m[1] * scale, COLOR_INDEX[best.color], best.track_id)
    vx, vy = best.v_mps[0] * scale, best.v_mps[1] * scale
    if math.hypot(vx, vy) <= _MIN_SPEED_R_PER_S and idx < len(snapshot.track_ids):
        tv = snapshot.v_mps[idx]
        vx, vy = float(tv[0]) * scale, float(tv[1]) * scale
    return idx, (vx, vy), (best.start_xy_m[0] * scale, best.start_xy_m[1] * scale), extra
