"""Persistent box identities from per-frame colour detections.

Boxes do not appear or vanish: the number of boxes of each colour is learned from the
first `init_s` seconds (or given), and from then on every box keeps one identity for the
whole video. A box hidden by the person is coasted by its Kalman filter (velocity damped
toward zero, covariance growing) and re-acquired under the same id when seen again.

Rules, in the order they are applied each frame:

1. Predict every track to the frame's time (dt from `t_ns`, so irregular rates work).
2. Per colour, match tracks to detections with the Hungarian method on the Gaussian
   negative log-likelihood, gated by the Mahalanobis distance and by a metric cap that
   grows with the time the track has been unseen (`gate_cap_sides` box sides, plus
   `coast_gate_speed_mps` times the unseen time, at most `max_gate_sides` box sides).
   A detection whose area differs from the box's usual area (partly occluded, or merged
   with a neighbour) updates with measurement noise inflated by the centroid shift that
   such an area change implies, side * |1 - area ratio| / 2.
   A partial view (`Detection.partial`: the convex hull of what shows of one box) of a box
   seen whole before (a view with no hull, no same-colour detection within `blob_link_sides`)
   and not held (below) measures instead the centre of a square of the box's side holding it
   that lies nearest to the track's last measured position (`use_partial_views`,
   `tracking.partial_view`): the least motion the view allows. Its noise is the centroid's
   area-inflated noise, capped at the detection noise combined with `partial_view_std_sides`
   box sides. A box pushed with the person behind it is then measured at its trailing end,
   where its centre is; one the person stands over or walks across stays where it was while
   the moving cover shifts the visible part. The reference is the last measurement, not the
   estimate: the measurement would otherwise follow the filter, whose velocity would carry a
   stopping box on across what the view allows (a re-acquired track has none: its first
   partial view is taken from its estimate). A box never seen whole (dark or pale, its colour
   gates shave every view) keeps its centroids: its views are not cut by a cover but thinned
   all round, and the least motion would lag it.
   A track unseen in the previous frame whose box was still when last seen (slower than
   `still_speed_sides_per_s`) adds to the motion model's likelihood `hidden_rest_weight` times
   that of a box still standing there (`association.rest_bonus_cost`): coasting widens the
   prediction as for a box that may be pushed at any time, so of two boxes the person stood
   over, the one hidden longer would otherwise lose its own reappearing view to the other.
   A box at rest under partial cover is held where it stood. Its visible part's centroid is
   off the box's centre by up to half a side, the same way while the person stands still
   and drifting as the person moves, so as a measurement it would drag a box at rest by
   centimetres and the push that brought it there would not end until the person left.
   A partial view is a detection below `partial_area_frac` of the usual area; its bound is
   the largest shift that hiding the rest of the square can cause (`occlusion_shift_sides`,
   plus `partial_margin_sides`). A box is at rest once its filtered speed has stayed below
   `hold_speed_sides_per_s` for `hold_still_s`. A hold starts on a partial view: where the
   box was last seen whole, if it was at rest then and the view lies within the bound of
   it (whatever biased views and coasting did to the track since, the box is there), else
   at the track's position if the box is at rest now (it came to rest under cover). Views
   above the partial threshold keep that rest position unless one lies `hold_break_sides`
   from it: as an arm arrives, the view shrinks by degrees and its centroid drifts, which
   raises the filtered speed before the cover begins. While
   held, every partial view within the bound of the hold is replaced by the hold position
   and the velocity is zeroed. The hold ends on a full view (its centroid is
   unbiased, so a box that did not move does not jump), or once the partial views have lain
   beyond the bound for `hold_release_s`, or at once when one lies `hold_break_sides` beyond
   it, or when the track goes unseen: a box pushed under cover leaves the bound within a few
   cm, a transient outlier (an arm's shadow) does not release it.
   Same-colour detections closer than `blob_link_sides` box sides form a cluster (the
   parts of one merged blob and the boxes touching it). A cluster with fewer members than
   same-colour tracks within `blob_reach_sides` of it (the tracks it covers; the reach
   grows with a member's area beyond the track's usual area, up to twice) was split into
   too few parts (a box in it is partly hidden, or blur shaved its area): its centres lie
   between boxes, so no track takes them (with the assignment maximising the number of
   matches, a track taking one would also push its neighbour onto a centre farther off).
   The covered tracks coast as hidden boxes do, with a zero-innovation update of std
   `split_std_sides` box sides: every frame for a still track (slower than
   `still_speed_sides_per_s` when last seen, and not held under partial cover then: the
   person is at that box), which stays put and confident; for a moving
   one (a box pushed into or past the others) only once its positional std passes that
   level, so its gate stays open to re-acquire the box from the first detection that is
   not ambiguous.
   A held track is still reported visible (`Track.visible`, what push detection reads) while
   its box is in view inside the merged blob: the cluster's detections add up to at least
   `blob_in_view_area_frac` of the usual areas of the tracks it covers (no box's worth of it is
   hidden by the person) and the track's filtered speed is below `still_speed_sides_per_s`.
   Its position stays the held one, so a box pushed into a group of its colour comes to rest
   where its coast ends after merging, instead of staying hidden for as long as the group
   stays merged. The track itself keeps counting as unseen (gates keep growing).
   Boxes are solid: an unseen track faster than `still_speed_sides_per_s` whose coast (its filter
   carries the last velocity on, decaying over `kalman.coast_velocity_tau_s`) brings it nearer
   than `coast_contact_sides` box sides to a track seen this frame or at rest stops where it
   first reached that distance, its velocity zeroed. A box the person pushes into a group while
   hiding it stops against the group, not its speed times the decay time (up to a side and more)
   farther, inside it, where a merged group would then hold it.
3. A colour with fewer tracks than its count gets a track from an unmatched detection
   that lies at least `min_birth_sep_sides` box sides away from its other tracks.
4. Other unmatched detections far from every same-colour track feed tentative
   candidates. A candidate seen in at least `candidate_hit_frac` of the frames for
   `candidate_confirm_s` re-acquires the nearest same-colour track that has not been
   seen since the candidate appeared and could have reached it, moving at
   `reacquire_speed_mps` meanwhile (a box that reappears outside its gate keeps its id; an
   extra box that shows while another is hidden does not take that one's). A candidate
   that persists for `extra_confirm_s` with no such track becomes a new track and the
   colour's count grows by one: the only way the number of tracks changes after
   initialisation.
"""

from __future__ import annotations

import math
from bisect import bisect_left, insort
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import NS_PER_S, Detection, Track
from pipeline.validation import check_at_most_s, check_positive
from tracking.association import (
    CHI2_2DOF_999,
    assign_per_color,
    euclidean_distance,
    gate,
    rest_bonus_cost,
    track_detection_costs,
)
from tracking.kalman import BoxFilter, CvModel, FilterBank, KalmanSettings
from tracking.partial_view import nearest_centre

# Bounded per-track area history; the usual area is a high quantile of it so that spells of
# partial occlusion do not shrink it.
_AREA_HISTORY = 128
# Seconds of frames without a detection (a blank lead-in) before the box counts' `init_s` start anyway.
MAX_LEAD_IN_S = 10.0
_AREA_QUANTILE = 0.9


# Upper bounds (s) of the tracker's times; a larger value is a slip of units or digits, not a choice.
# Ten minutes for the learning of the box counts (every frame until then is held back) and for the
# confirmation of a new box (none is born before it): longer than a whole recording of a few goals.
# A minute for the hysteresis of a candidate or a hold, which act within a second or two.
MAX_TIMES_S = {
    "init_s": 600.0,
    "extra_confirm_s": 600.0,
    "candidate_confirm_s": 60.0,
    "candidate_max_gap_s": 60.0,
    "hold_still_s": 60.0,
    "hold_release_s": 60.0,
}


@dataclass(frozen=True)
class TrackerParams:
    """Settings of `BoxTracker` (see the module docstring for the rules they drive).

    counts_per_color: boxes per colour, e.g. {"red": 3, "green": 2}; None learns them as
        the `count_quantile` quantile of per-frame detection counts over `init_s` seconds from the
        first frame with a detection (frames before it, a blank lead-in, are not counted).
    box_side_m: box side in metres; None estimates it from the detections (pixel area and
        the pixel-to-metre scale implied by pairs of detections), else `default_box_side_m`.
    gate_d2: squared-Mahalanobis gate (chi-square, 2 dof).
    """

    kalman: KalmanSettings = field(default_factory=KalmanSettings)  # noise settings of each box's filter
    counts_per_color: dict[str, int] | None = None  # boxes per colour, e.g. { red = 3, green = 2 }; unset: learned
    init_s: float = 2.0  # seconds of detections the box counts are learned from
    count_quantile: float = 0.8  # learned count: this quantile of the per-frame detection counts
    box_side_m: float | None = None  # box side; unset: estimated from the detections
    default_box_side_m: float = 0.15  # the tracker's gates' box side when it cannot be estimated
    gate_d2: float = CHI2_2DOF_999  # squared-Mahalanobis association gate (chi-square, 2 dof, 99.9 %)
    gate_cap_sides: float = 1.5  # metric gate cap for a track just seen, in box sides
    coast_gate_speed_mps: float = 0.3  # the cap grows by this speed times the time the track is unseen
    max_gate_sides: float = 4.0  # ... up to this many box sides
    min_birth_sep_sides: float = 1.0  # a new track needs this distance to its colour's other tracks
    candidate_confirm_s: float = 1.0  # a far detection seen this long re-acquires a lost same-colour track
    extra_confirm_s: float = 5.0  # ... or, with none to re-acquire, after this long becomes a new box
    reacquire_speed_mps: float = 1.0  # a lost track re-acquires only a candidate it could have reached at this speed
    candidate_hit_frac: float = 0.7  # fraction of frames a candidate must be seen in
    candidate_max_gap_s: float = 0.5  # a candidate unseen longer than this is dropped
    blob_link_sides: float = 1.25  # same-colour detections closer than this form one cluster
    blob_reach_sides: float = 1.0  # tracks within this of a cluster are covered by it
    split_std_sides: float = 0.5  # measurement std of the zero-innovation update of held tracks
    still_speed_sides_per_s: float = 0.5  # held tracks slower than this stay put every frame
    blob_in_view_area_frac: float = 0.75  # a held track counts as seen while its cluster shows this much area
    partial_area_frac: float = 0.8  # a detection below this fraction of the usual area is a partial view
    partial_margin_sides: float = 0.1  # slack on the occlusion shift bound of a partial view, in box sides
    hold_speed_sides_per_s: float = 0.1  # a box slower than this (filtered) ...
    hold_still_s: float = 0.5  # ... for this long is at rest: a partial view then holds it
    hold_release_s: float = 0.2  # a hold ends after partial views beyond the bound for this long
    hold_break_sides: float = 0.2  # ... or at once when one lies this far beyond it, in box sides
    hidden_rest_weight: float = 0.5  # a box hidden while still: weight of "still there" beside the motion model
    # Boxes are solid: a hidden box's coast (the filter carries its last velocity on, decaying) ends
    # where it would reach a box seen this frame or at rest, whose centre a square can come no nearer
    # to than one side, and its velocity is zeroed: it was pushed against that box.
    coast_contact_sides: float = 1.0  # a coasting box stops this many box sides from another box's centre; 0: never
    # A partial view (`Detection.partial`) updates its track with the centre a square holding it can
    # have nearest to the last measured position (`tracking.partial_view`), not with the visible
    # part's centroid: a box half hidden while the person pushes, stands over or walks across it
    # then stays where the view allows.
    use_partial_views: bool = True  # measure a detection with a visible hull at a centre a square holding it allows
    partial_view_std_sides: float = 0.05  # std of that measured centre (the hull's fit), in box sides

    def __post_init__(self) -> None:
        if not isinstance(self.kalman, KalmanSettings):
            raise ConfigError(f"tracking.kalman must be KalmanSettings, got {type(self.kalman).__name__}")
        if self.counts_per_color is not None:
            if not isinstance(self.counts_per_color, dict):
                raise ConfigError("tracking.counts_per_color must be a dict colour -> count >= 0, or None")
            for color, n in self.counts_per_color.items():
                if not isinstance(color, str) or not isinstance(n, int) or isinstance(n, bool) or n < 0:
                    raise ConfigError(f"tracking.counts_per_color[{color!r}] must be an int >= 0, got {n!r}")
        for key in (
            "init_s",
            "default_box_side_m",
            "gate_d2",
            "gate_cap_sides",
            "coast_gate_speed_mps",
            "max_gate_sides",
            "min_birth_sep_sides",
            "candidate_confirm_s",
            "extra_confirm_s",
            "reacquire_speed_mps",
            "candidate_max_gap_s",
            "blob_link_sides",
            "blob_reach_sides",
            "split_std_sides",
            "still_speed_sides_per_s",
            "partial_margin_sides",
            "hold_speed_sides_per_s",
            "hold_still_s",
            "hold_release_s",
            "hold_break_sides",
            "partial_view_std_sides",
        ):
            check_positive("tracking", key, getattr(self, key))
        check_at_most_s("tracking", self, MAX_TIMES_S)
        if not isinstance(self.use_partial_views, bool):
            raise ConfigError(f"tracking.use_partial_views must be true or false, got {self.use_partial_views!r}")
        if self.box_side_m is not None:
            check_positive("tracking", "box_side_m", self.box_side_m)
        for key in ("count_quantile", "candidate_hit_frac", "blob_in_view_area_frac", "partial_area_frac"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and 0.0 < v <= 1.0):
                raise ConfigError(f"tracking.{key} must be in (0, 1], got {v!r}")
        for key in ("hidden_rest_weight", "coast_contact_sides"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v < math.inf):
                raise ConfigError(f"tracking.{key} must be a number >= 0, got {v!r}")
        if self.max_gate_sides < self.gate_cap_sides:
            raise ConfigError(
                f"tracking.max_gate_sides must be >= gate_cap_sides ({self.gate_cap_sides}), got {self.max_gate_sides}"
            )
        if self.extra_confirm_s < self.candidate_confirm_s:
            raise ConfigError(
                f"tracking.extra_confirm_s must be >= candidate_confirm_s ({self.candidate_confirm_s}), "
                f"got {self.extra_confirm_s}"
            )


def occlusion_shift_sides(visible_frac: float) -> float:
    """The visible fraction of a square's area -> the largest distance, in sides, between the
    centroid of a visible part of that area and the square's centre.

    The visible part farthest off-centre lies beyond a straight cut: across the square (a
    strip, shift (1 - a) / 2) or across a corner. A corner triangle of area a <= 1/2 has legs
    sqrt(2 a) and its centroid at sqrt(2) (1/2 - sqrt(2 a) / 3) from the centre; for a > 1/2
    the hidden corner (area q = 1 - a, centroid at sqrt(2) (1/2 - sqrt(2 q) / 3)) moves the
    rest's centroid by q / a of that distance. The bound is the larger of the two. Plain floats:
    a frame asks it only for its few partial views.
    """
    a = min(max(visible_frac, 1e-6), 1.0)
    q = 1.0 - a
    if a <= 0.5:
        corner = math.sqrt(2.0) * (0.5 - math.sqrt(2.0 * a) / 3.0)
    else:
        corner = q / a * math.sqrt(2.0) * (0.5 - math.sqrt(2.0 * q) / 3.0)
    return max(0.5 * q, corner)


class IdCounter:
    """Hands out track ids 0, 1, 2, ... for one tracker."""

    def __init__(self) -> None:
        self._next = 0

    def next(self) -> int:
        value = self._next
        self._next += 1
        return value


def _lone_detections(z: np.ndarray, colors: np.ndarray, link_m: float) -> list[bool]:
    """(K,2) detections and (K,) colour codes -> whether each has no same-colour detection within
    `link_m`: a box seen on its own, not a piece of a split blob nor touching a neighbour."""
    d2 = ((z[:, None, :] - z[None, :, :]) ** 2).sum(axis=2)
    near = (d2 <= link_m * link_m) & (colors[:, None] == colors[None, :])
    return (near.sum(axis=1) == 1).tolist()  # itself only


class AreaHistory:
    """The last `maxlen` blob areas of a track (px) and their `quantile` quantile.

    `usual_px` equals `np.quantile(list(history), quantile)` (numpy's default linear
    method) but reads a sorted copy of the window that each `append` keeps up to date, so
    asking for it every frame costs no sort.
    """

    def __init__(self, first_px: float, *, maxlen: int = _AREA_HISTORY, quantile: float = _AREA_QUANTILE) -> None:
        self.quantile = float(quantile)
        self._window: deque[float] = deque(maxlen=maxlen)
        self._sorted: list[float] = []
        self.append(first_px)

    def append(self, area_px: float) -> None:
        value = float(area_px)
        if len(self._window) == self._window.maxlen:
            del self._sorted[bisect_left(self._sorted, self._window[0])]
        self._window.append(value)
        insort(self._sorted, value)

    def __len__(self) -> int:
        return len(self._window)

    def __iter__(self) -> Iterator[float]:
        return iter(self._window)

    @property
    def usual_px(self) -> float:
        """Linear-interpolated quantile of the window: index h = (n - 1) q between order statistics."""
        a = self._sorted
        n = len(a)
        h = (n - 1) * self.quantile
        if h >= n - 1:
            return a[-1]
        lo = math.floor(h)
        gamma = h - lo
        diff = a[lo + 1] - a[lo]
        # numpy's lerp: from the nearer end, so the result is exact at gamma 0 and 1
        return a[lo + 1] - diff * (1.0 - gamma) if gamma >= 0.5 else a[lo] + diff * gamma


class BoxTrack:
    """One box: its filter, colour, id and when it was last seen."""

    def __init__(self, track_id: int, color: str, filt: BoxFilter, t_ns: int, area_px: float) -> None:
        self.track_id = track_id
        self.color = color
        self.filter = filt
        self.last_seen_ns = t_ns
        self.visible = True
        # Held inside a merged blob that shows every box it covers: in view, though unmeasured.
        self.in_blob = False
        self.areas = AreaHistory(area_px)
        # Speed after the last real detection (m/s): whether an unseen box was being pushed.
        self.seen_speed_mps = 0.0
        # Filtered position [x, y] m when last seen: where a box hidden while still most likely stands.
        self.seen_xy: list[float] | None = None
        # Whether its last view was held (partly covered at rest): the person is at the box.
        self.held_when_seen = False
        # Since when (ns) the filtered speed has stayed below the hold speed; None while faster.
        self.slow_since_ns: int | None = None
        # Rest position (2,) m of a hold under partial cover, and since when (ns) the partial
        # views have lain beyond the occlusion bound (None while within it).
        self.hold_xy: np.ndarray | None = None
        self.hold_out_since_ns: int | None = None
        # Position (2,) m at the last full view if the box was at rest then, else None.
        self.full_rest_xy: np.ndarray | None = None
        # The position its last detection gave (a partial view's completed centre, a hold's position).
        self.measured_xy: tuple[float, float] | None = None
        # Whether a detection of it has been whole: no partial view, and on its own (`_lone_detections`).
        self.seen_whole = False

    def predict(self, dt_s: float) -> None:
        self.filter.predict(dt_s, coasting=not self.visible)
        self.visible = False

    def update(self, xy_m: np.ndarray, *, meas_std_m: float, area_px: float, t_ns: int) -> None:
        self.filter.update(xy_m, meas_std_m=meas_std_m)
        self.seen(area_px=area_px, t_ns=t_ns)

    def seen(self, *, area_px: float, t_ns: int) -> None:
        """Book-keeping of a detection whose filter update was done (batched) elsewhere."""
        self.areas.append(area_px)
        self.last_seen_ns = t_ns
        self.visible = True

    @property
    def usual_area_px(self) -> float:
        return self.areas.usual_px

    def unseen_s(self, t_ns: int) -> float:
        return (t_ns - self.last_seen_ns) / NS_PER_S

    def record(self, frame: int, t_ns: int) -> Track:
        x = self.filter.kf.x.tolist()
        return Track(
            frame=frame,
            t_ns=t_ns,
            track_id=self.track_id,
            color=self.color,
            xy_m=(x[0], x[1]),
            v_mps=(x[2], x[3]),
            visible=self.visible or self.in_blob,
            pos_std_m=self.filter.pos_std_m,
        )


class _Candidate:
    """A tentative box: unexplained detections of one colour that persist in one place."""

    def __init__(self, color: str, filt: BoxFilter, t_ns: int, area_px: float) -> None:
        self.color = color
        self.filter = filt
        self.t_first_ns = t_ns
        self.t_last_ns = t_ns
        self.frames = 1
        self.hits = 1
        self.area_px = float(area_px)
        self.seen = True

    def update(self, xy_m: np.ndarray, area_px: float, t_ns: int) -> None:
        self.filter.update(xy_m)
        self.hits += 1
        self.t_last_ns = t_ns
        self.area_px = float(area_px)
        self.seen = True

    def age_s(self, t_ns: int) -> float:
        return (t_ns - self.t_first_ns) / NS_PER_S


FrameTracks = tuple[int, int, list[Track]]  # (frame, t_ns, tracks)


def _estimate_m_per_px(frames: list[list[Detection]]) -> float | None:
    """Pixel-to-metre scale from pairs of detections in the same frame (calibration is a similarity)."""
    ratios = []
    for dets in frames:
        if len(dets) < 2:
            continue
        px = np.array([d.xy_px for d in dets], dtype=float)
        m = np.array([d.xy_m for d in dets], dtype=float)
        dpx = euclidean_distance(px, px)
        dm = euclidean_distance(m, m)
        ok = dpx > 5.0
        ratios.extend((dm[ok] / dpx[ok]).tolist())
    return float(np.median(ratios)) if ratios else None


def detection_clusters(xy_m: np.ndarray, colors: list[str], *, link_m: float) -> np.ndarray:
    """(K,2) detections and their K colours -> (K,) cluster labels (the smallest member index).

    Single linkage: same-colour detections closer than `link_m` share a cluster. Separate blobs
    of one colour are at least a box side apart, so with `link_m` a little over one side a
    cluster holds the parts of one merged blob and the boxes touching it.
    """
    xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    col = np.asarray(colors)
    adj = (euclidean_distance(xy_m, xy_m) < link_m) & (col[:, None] == col[None, :])  # (K,K), diagonal set
    return np.array(_component_labels(adj), dtype=np.int64)


def _component_labels(adj: np.ndarray) -> list[int]:
    """(K,K) symmetric adjacency -> each node's connected component, labelled by its smallest member.

    Union-find over the few linked pairs in plain Python: a frame links a handful of its dozen
    detections, fewer steps than array passes of label propagation cost."""
    k = adj.shape[0]
    parent = list(range(k))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = i = parent[parent[i]]
        return i

    rows, cols = adj.nonzero()
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        if i < j:
            ri, rj = root(i), root(j)
            # The smaller root stays a root: every component's root is its smallest member.
            if ri < rj:
                parent[rj] = ri
            elif rj < ri:
                parent[ri] = rj
    return [root(i) for i in range(k)]


def cluster_cover(
    dist_m: np.ndarray, track_colors: list[str], det_xy_m: np.ndarray, det_colors: list[str], *,
    link_m: float, reach_m: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(N,K) track-detection distances, N track colours, (K,2) detections, K colours
    -> ((K,) ambiguous, (N,K) covered).

    Track i covers detection k when it lies within `reach_m` (a scalar, or (N,K) per pair)
    of any member of k's cluster (`detection_clusters`) and has its colour. A detection is
    ambiguous when its cluster has fewer members than tracks covering it: the blob was split
    into too few parts (a box in it is partly hidden, or blur shaved its area), so its
    centres lie between boxes and say little about where any one box is.
    """
    n, k = len(track_colors), len(det_colors)
    if k == 0 or n == 0:
        return np.zeros(k, dtype=bool), np.zeros((n, k), dtype=bool)
    det_col = np.asarray(det_colors)
    near = (np.asarray(dist_m) <= reach_m) & (np.asarray(track_colors)[:, None] == det_col[None, :])  # (N,K)
    near_count = np.add.reduce(near, axis=0)  # (K,) tracks near each detection
    if near_count.max() <= 1:
        # A cluster of m members whose members each have at most one track near covers at
        # most m tracks: nothing is ambiguous, whatever the clusters (the common frame).
        return np.zeros(k, dtype=bool), near
    xy_m = np.asarray(det_xy_m, dtype=float).reshape(-1, 2)
    linked = (euclidean_distance(xy_m, xy_m) < link_m) & (det_col[:, None] == det_col[None, :])
    if int(np.add.reduce(linked, axis=None)) == k:
        # Only the diagonal: every cluster is one detection, covered by the tracks near it.
        return near_count > 1, near
    labels = np.array(_component_labels(linked))
    # (K,K) same cluster; a track covers a detection's cluster when it is near any member of it.
    same = labels[:, None] == labels[None, :]
    covered = (near.astype(np.int32) @ same.astype(np.int32)) > 0  # (N,K)
    return np.add.reduce(covered, axis=0) > np.add.reduce(same, axis=0), covered


def clusters_in_view(
    covered: np.ndarray, usual_area_px: np.ndarray, det_xy_m: np.ndarray, det_colors: np.ndarray,
    det_area_px: np.ndarray, ambiguous: np.ndarray, *, link_m: float, min_area_frac: float,
) -> np.ndarray:
    """(N,K) covered (`cluster_cover`), (N,) tracks' usual areas, (K,2) detections, K colours,
    (K,) areas px, (K,) ambiguous -> (N,) bool: the track covers an ambiguous cluster whose
    detections add up to at least `min_area_frac` of the usual areas of the tracks it covers.

    Merged boxes lose the fringe along their shared edges, so a complete group measures a
    little less than the sum of its boxes; a box's worth hidden (the person over the group)
    takes a larger share off, the more so the fewer boxes the group holds.
    """
    out = np.zeros(covered.shape[0], dtype=bool)
    amb = np.flatnonzero(ambiguous)
    if len(amb) == 0:
        return out
    labels = detection_clusters(det_xy_m[amb], det_colors[amb].tolist(), link_m=link_m)
    for lab in np.unique(labels).tolist():
        members = amb[labels == lab]
        tracks = covered[:, members].any(axis=1)
        if tracks.any() and det_area_px[members].sum() >= min_area_frac * usual_area_px[tracks].sum():
            out |= tracks
    return out


def ambiguous_detections(
    dist_m: np.ndarray, track_colors: list[str], det_xy_m: np.ndarray, det_colors: list[str], *,
    link_m: float, reach_m: float | np.ndarray,
) -> np.ndarray:
    """(N,K) distances, N track colours, (K,2) detections, K colours, `reach_m` scalar or
    (N,K) -> (K,) bool: the ambiguous detections of `cluster_cover`."""
    return cluster_cover(dist_m, track_colors, det_xy_m, det_colors, link_m=link_m, reach_m=reach_m)[0]


class BoxTracker:
    """Tracks every box of every colour; one `update` per video frame."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params if params is not None else TrackerParams()
        self._ids = IdCounter()
        self._tracks: list[BoxTrack] = []
        self._candidates: list[_Candidate] = []
        self._counts: dict[str, int] | None = (
            dict(self.params.counts_per_color) if self.params.counts_per_color is not None else None
        )
        self._side_m: float | None = self.params.box_side_m
        self._buffer: list[tuple[list[Detection], int, int]] = []
        self._t0_ns: int | None = None
        self._first_ns: int | None = None
        self._last_t_ns: int | None = None
        self._birth_from_frame: dict[str, int] = {}
        self._model = CvModel(self.params.kalman)
        # Stacked states of the tracks (rows 0..N-1, in `_tracks` order) and then the candidates.
        self._bank = FilterBank(self._model)
        self._codes: dict[str, int] = {}
        # (N,) tracks unseen in the previous frame, set by each step's prediction.
        self._coasting = np.zeros(0, dtype=bool)

    # -- public -------------------------------------------------------------------------------

    @property
    def counts_per_color(self) -> dict[str, int] | None:
        """Boxes per colour once known (learned or given), else None."""
        return None if self._counts is None else dict(self._counts)

    @property
    def box_side_m(self) -> float:
        """Box side used for gates, in metres (estimated, given, or the default)."""
        return self._side_m if self._side_m is not None else self.params.default_box_side_m

    def update(self, detections: list[Detection], *, frame: int, t_ns: int) -> list[Track]:
        """Consume one frame's detections; return the confirmed tracks sorted by track_id.

        Call every frame, even with no detections: hidden boxes are coasted and keep their
        ids, and the returned list has one entry per box (visible=False when predicted).
        Until the counts per colour are known (when learned: `init_s` seconds from the first frame
        with a detection) the frames are buffered and an empty list is returned; the buffer is then replayed.
        Use `update_frames` to also receive the tracks of the buffered frames.
        """
        done = self.update_frames(detections, frame=frame, t_ns=t_ns)
        return done[-1][2] if done else []

    def update_frames(self, detections: list[Detection], *, frame: int, t_ns: int) -> list[FrameTracks]:
        """Consume one frame's detections; return (frame, t_ns, tracks) for every frame this call
        completed: none while the first `init_s` seconds (from the first frame with a detection, or
        `MAX_LEAD_IN_S` into a stream with none) are buffered, all buffered frames (in order) once the
        counts are learned, one per call after that."""
        dets = list(detections)
        if self._first_ns is None:
            self._first_ns = t_ns
        if self._t0_ns is None and (dets or (t_ns - self._first_ns) / NS_PER_S >= MAX_LEAD_IN_S):
            # The counts' seconds start with the first box seen: frames before it (a blank lead-in)
            # show no scene to count. A stream that shows none for MAX_LEAD_IN_S starts them anyway,
            # so that it is not held back to its end.
            self._t0_ns = t_ns
        if self._counts is None:
            self._buffer.append((dets, frame, t_ns))
            if self._t0_ns is None or (t_ns - self._t0_ns) / NS_PER_S < self.params.init_s:
                return []
            return self.flush()
        if self._side_m is None:
            m_per_px = _estimate_m_per_px([dets])
            if m_per_px is not None:
                self._side_m = m_per_px * math.sqrt(float(np.median([d.area_px for d in dets])))
        return [(frame, t_ns, self._step(dets, frame, t_ns))]

    def flush(self) -> list[FrameTracks]:
        """Learn the counts from whatever is buffered (a video shorter than `init_s`) and track it."""
        if self._counts is not None or not self._buffer:
            return []
        self._learn_from_buffer()
        out = [(b_frame, b_t, self._step(b_dets, b_frame, b_t)) for b_dets, b_frame, b_t in self._buffer]
        self._buffer = []
        return out

    # -- initialisation -----------------------------------------------------------------------

    def _learn_from_buffer(self) -> None:
        since = [b for b in self._buffer if self._t0_ns is None or b[2] >= self._t0_ns]
        frames = [b[0] for b in since]
        colors = sorted({d.color for dets in frames for d in dets})
        counts: dict[str, int] = {}
        for color in colors:
            per_frame = np.array([sum(d.color == color for d in dets) for dets in frames])
            n = int(np.quantile(per_frame, self.params.count_quantile, method="inverted_cdf"))
            counts[color] = n
            hit = np.flatnonzero(per_frame == n)
            self._birth_from_frame[color] = since[int(hit[0])][1] if len(hit) else since[0][1]
        self._counts = counts
        if self._side_m is None:
            m_per_px = _estimate_m_per_px(frames)
            areas = [d.area_px for dets in frames for d in dets]
            if m_per_px is not None and areas:
                self._side_m = m_per_px * math.sqrt(float(np.median(areas)))

    # -- per frame ----------------------------------------------------------------------------

    def _new_filter(self, xy_m: np.ndarray) -> BoxFilter:
        return BoxFilter(xy_m, self.params.kalman, model=self._model)

    def _step(self, dets: list[Detection], frame: int, t_ns: int) -> list[Track]:
        side = self.box_side_m
        dt_s = 0.0 if self._last_t_ns is None else max(0.0, (t_ns - self._last_t_ns) / NS_PER_S)
        self._last_t_ns = t_ns
        # Every track and candidate predicted in one pass over the bank's stacked states;
        # equivalent to calling each one's predict.
        n = len(self._tracks)
        bank = self._bank
        bank.bind([tr.filter for tr in self._tracks] + [c.filter for c in self._candidates])
        coasting = np.array(
            [not tr.visible for tr in self._tracks] + [not c.seen for c in self._candidates], dtype=bool
        )
        # Where each track was after the previous frame: a partial view moves it no farther than it must.
        last_xy = bank.X[:n, :2].copy()
        X, P = bank.predict(dt_s, coasting)
        self._coasting = coasting[:n]
        for tr in self._tracks:
            tr.visible = False
            tr.in_blob = False
        for c in self._candidates:
            c.frames += 1
            c.seen = False

        # Copies: the bank's arrays change in place with the updates below.
        unmatched = self._match_tracks(dets, t_ns, side, X[:n, :2].copy(), P[:n, :2, :2].copy(), last_xy)
        for tr in self._tracks:
            if not tr.visible:
                # Unseen, the box may be pushed away: a hold starts afresh when it is seen.
                tr.hold_xy = None
        if self.params.coast_contact_sides > 0.0:
            self._stop_coasts_at_contact(last_xy, self.params.coast_contact_sides * side, side)
        unmatched = self._birth(dets, unmatched, frame, t_ns, side)
        self._feed_candidates(dets, unmatched, t_ns, side)
        self._promote_candidates(t_ns)

        return self._records(frame, t_ns)

    def _stop_coasts_at_contact(self, last_xy: np.ndarray, contact_m: float, side: float) -> None:
        """Unseen tracks (not held in a merged blob) faster than `still_speed_sides_per_s` whose step
        since the last frame, from last_xy (N,2), brought them nearer than contact_m to a track seen
        this frame or slower than that, are put back where the step first reached that distance, at
        rest."""
        tracks = self._tracks
        n = len(tracks)
        if n < 2 or all(tr.visible or tr.in_blob for tr in tracks):
            return  # no track coasts unseen (the common frame): nothing moves here
        X = self._bank.X
        xy, v = X[:n, :2], X[:n, 2:]
        still_mps = self.params.still_speed_sides_per_s * side
        speed = np.hypot(v[:, 0], v[:, 1])
        # Seen, held in a blob, or slower than that (a box coasting that slowly drifts by millimetres:
        # no overshoot to stop): what the others stop against, and never moved here.
        solid = np.array([tr.visible or tr.in_blob for tr in tracks]) | (speed <= still_mps)
        c2 = contact_m * contact_m
        for i in np.flatnonzero(~solid).tolist():
            p0, step = last_xy[i], xy[i] - last_xy[i]
            q = xy[solid]
            d1 = q - xy[i]
            near = (d1 * d1).sum(axis=1) < c2
            if not near.any():
                continue
            # Solve |p0 + s step - q| = contact for the first s in [0, 1], per box reached; a box
            # already nearer than contact before the step (overlapping views) does not stop it.
            q = q[near]
            w = p0 - q  # (K,2)
            a = float(step @ step)
            b = 2.0 * (w @ step)
            c = (w * w).sum(axis=1) - c2
            if a <= 0.0 or (c < 0.0).all():
                continue
            disc = np.maximum(b * b - 4.0 * a * c, 0.0)
            s = (-b - np.sqrt(disc)) / (2.0 * a)
            s = s[(c >= 0.0) & (s >= 0.0) & (s <= 1.0)]
            if not len(s):
                continue
            X[i, :2] = p0 + float(s.min()) * step
            X[i, 2:] = 0.0

    def _records(self, frame: int, t_ns: int) -> list[Track]:
        """Every track's `BoxTrack.record`, sorted by id, from the bank's stacked states."""
        tracks = self._tracks
        if not tracks:
            return []
        # Births and re-acquisitions replace filters: the bank takes them up (a no-op otherwise).
        self._bank.bind([tr.filter for tr in tracks] + [c.filter for c in self._candidates])
        n = len(tracks)
        X, P = self._bank.X[:n], self._bank.P[:n]
        ids = [tr.track_id for tr in tracks]
        if ids != sorted(ids):
            order = sorted(range(n), key=ids.__getitem__)
            tracks = [tracks[i] for i in order]
            X, P = X[order], P[order]
        pos_std = np.sqrt(0.5 * (P[:, 0, 0] + P[:, 1, 1])).tolist()
        return [
            Track(frame, t_ns, tr.track_id, tr.color, (x[0], x[1]), (x[2], x[3]), tr.visible or tr.in_blob, std)
            for tr, x, std in zip(tracks, X.tolist(), pos_std, strict=True)
        ]

    def _color_codes(self, colors: list[str]) -> np.ndarray:
        """Colour names -> (n,) small ints, one per name for the tracker's lifetime (cheap to compare)."""
        codes = self._codes
        for c in colors:
            if c not in codes:
                codes[c] = len(codes)
        return np.array([codes[c] for c in colors], dtype=np.int64)

    def _match_tracks(
        self, dets: list[Detection], t_ns: int, side: float, pred: np.ndarray, cov: np.ndarray, last_xy: np.ndarray
    ) -> list[int]:
        """Update matched tracks; return indices of unmatched detections.

        pred (N,2) and cov (N,2,2) are the tracks' predicted positions and covariances, last_xy (N,2)
        their positions after the previous frame.
        """
        p = self.params
        tracks = self._tracks
        if not tracks or not dets:
            return list(range(len(dets)))
        zk = np.array([(d.xy_m[0], d.xy_m[1], d.area_px) for d in dets], dtype=float)  # (K,3)
        z = zk[:, :2]  # (K,2)
        area = zk[:, 2]  # (K,)
        usual = np.array([tr.areas.usual_px for tr in tracks])  # (N,)
        ratio = area[None, :] / np.maximum(usual[:, None], 1e-9)  # (N,K)
        # Centroid shift of a box whose visible area is a fraction `ratio` of the whole (or a
        # blob merged with a neighbour): about side * |1 - ratio| / 2.
        shift = side * np.minimum(np.abs(1.0 - ratio), 1.0) / 2.0
        meas_std = np.sqrt(p.kalman.pos_meas_std_m**2 + shift**2)  # (N,K)
        cost, d2, dist = track_detection_costs(pred, cov, meas_std, z)
        if p.hidden_rest_weight > 0.0 and self._coasting.any():
            rest = self._hidden_at_rest(side)
            if rest.any():
                rest_xy = np.array([tracks[i].seen_xy for i in np.flatnonzero(rest).tolist()])
                cost[rest] = rest_bonus_cost(cost[rest], rest_xy, meas_std[rest], z, p.hidden_rest_weight)
        # One array of each side's colour codes, shared by the cluster test and the assignment.
        track_colors = self._color_codes([tr.color for tr in tracks])
        det_colors = self._color_codes([d.color for d in dets])
        # A blob larger than one box has the rest of its area (a neighbour merged with it)
        # attached somewhere: its reach grows by the excess, up to one more box side.
        # (np.clip's own operation, without its wrapper's cost)
        reach = p.blob_reach_sides * side * np.minimum(np.maximum(ratio, 1.0), 2.0)  # (N,K)
        ambiguous, covered = cluster_cover(
            dist, track_colors, z, det_colors, link_m=p.blob_link_sides * side, reach_m=reach,
        )
        any_ambiguous = bool(ambiguous.any())
        if any_ambiguous:
            # Centres of a blob that covers more boxes than it was split into sit between
            # boxes: taking one would drag a track toward its neighbour (and, with the
            # assignment maximising the number of matches, push its neighbour onto a centre
            # farther off). The covered tracks wait for the blob to be resolved.
            cost[:, ambiguous] = np.inf
            held = covered[:, ambiguous].any(axis=1)
            in_view = clusters_in_view(
                covered, usual, z, det_colors, area, ambiguous,
                link_m=p.blob_link_sides * side, min_area_frac=p.blob_in_view_area_frac,
            )
        unseen = (t_ns - np.array([tr.last_seen_ns for tr in tracks], dtype=np.int64)) / NS_PER_S
        cap = np.minimum(p.max_gate_sides * side, p.gate_cap_sides * side + p.coast_gate_speed_mps * unseen)
        gated = gate(cost, d2, dist, d2_max=p.gate_d2, max_dist_m=cap, min_dist_m=0.5 * side)
        matches, _, un_cols = assign_per_color(gated, track_colors, det_colors)
        if len(matches):
            rows, cols = matches[:, 0], matches[:, 1]
            z_meas, completed = self._partial_view_centres(dets, rows, cols, z, last_xy)
            held_xy = self._occlusion_holds(rows, ratio[rows, cols], z[cols], z_meas, pred[rows], t_ns, side)
            if held_xy is None:  # no track held (most frames): the measured positions are the detections' own
                hold_rows, z_rows = np.zeros(len(rows), dtype=bool), z_meas
            else:
                hold_rows = ~np.isnan(held_xy[:, 0])
                z_rows = np.where(hold_rows[:, None], held_xy, z_meas)
            z_std = meas_std[rows, cols]
            if completed.any():
                # The square takes up the centroid's offset: only the fit's own error remains.
                fit_std = math.hypot(p.kalman.pos_meas_std_m, p.partial_view_std_sides * side)
                free = completed & ~hold_rows
                z_std[free] = np.minimum(z_std[free], fit_std)
            x_post, _ = self._bank.update(rows, z_rows, z_std)
            if held_xy is None:
                xy_post, held_now = x_post[:, :2].tolist(), [False] * len(rows)
            else:
                # At rest where it stood: position kept, velocity zero (the bank's rows are
                # the filters' states).
                idx = rows[hold_rows]
                self._bank.X[idx, :2] = held_xy[hold_rows]
                self._bank.X[idx, 2:] = 0.0
                x_post = x_post.copy()
                x_post[hold_rows, 2:] = 0.0
                # A held box is where it is held: that is also where it stays if it is hidden next.
                xy_post = np.where(hold_rows[:, None], held_xy, x_post[:, :2]).tolist()
                held_now = hold_rows.tolist()
            speed_post = np.hypot(x_post[:, 2], x_post[:, 3]).tolist()
            slow_mps = p.hold_speed_sides_per_s * side
            # Only needed while a matched track has not been seen whole yet (the first seconds, mostly).
            lone = (
                _lone_detections(z, det_colors, p.blob_link_sides * side)
                if not all(tracks[i].seen_whole for i in rows.tolist()) else None
            )
            measured = z_rows.tolist()
            areas = area.tolist()
            for j, (i, k, v) in enumerate(zip(rows.tolist(), cols.tolist(), speed_post, strict=True)):
                tr = tracks[i]
                tr.seen(area_px=areas[k], t_ns=t_ns)
                tr.measured_xy = (measured[j][0], measured[j][1])
                if lone is not None and lone[k] and dets[k].partial is None:
                    tr.seen_whole = True
                tr.seen_xy = xy_post[j]
                tr.held_when_seen = held_now[j]
                tr.seen_speed_mps = v
                if v > slow_mps:
                    tr.slow_since_ns = None
                elif tr.slow_since_ns is None:
                    tr.slow_since_ns = t_ns
            if any_ambiguous:
                held[rows] = False
        if not any_ambiguous:
            # No blob holds a track (the common frame): nothing below applies.
            return un_cols.tolist()
        covered_held = held.copy()
        split_std = p.split_std_sides * side
        # A held box coasts (velocity damped as a hidden box's) and gets a zero-innovation
        # pseudo-measurement of a split centre's std. For a still box that is every frame: it
        # stays put and confident, so it keeps its own detection when the blob is resolved.
        # A moving one (pushed into or past the others) gets it only once its positional
        # variance passes that level, so it does not grow unbounded; repeated every frame
        # it would shrink the variance and close the gate on the box pushed on.
        # Judged by the speed when last seen: a hidden box's velocity decays by model, not
        # because the box stopped. A box last seen held under partial cover counts as moving:
        # the person is at it, and a push that starts while its view is merged into the blob
        # would leave a confident track behind with a gate too narrow to follow it out.
        still_mps = p.still_speed_sides_per_s * side
        still = np.array([tr.seen_speed_mps <= still_mps and not tr.held_when_seen for tr in tracks], dtype=bool)
        held &= still | (np.maximum(cov[:, 0, 0], cov[:, 1, 1]) > split_std**2)
        if held.any():
            idx = np.flatnonzero(held)
            self._bank.update(idx, pred[idx], np.full(len(idx), split_std))
        # Held boxes in view; a moving one (velocity not yet damped out) is not reported at a
        # position it is still coasting through.
        for i in np.flatnonzero(in_view & covered_held).tolist():
            tr = tracks[i]
            vx, vy = tr.filter.kf.x[2:4].tolist()
            tr.in_blob = math.hypot(vx, vy) <= p.still_speed_sides_per_s * side
        return [k for k in un_cols.tolist() if not ambiguous[k]]

    def _partial_view_centres(
        self, dets: list[Detection], rows: np.ndarray, cols: np.ndarray, z: np.ndarray, last_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(M,2) position each matched detection measures, and (M,) whether it is a partial view's
        completed centre (`tracking.partial_view.nearest_centre` from the track's last measured
        position) rather than the detection's centroid."""
        z_meas = z[cols]  # a gather: a copy already
        completed = np.zeros(len(rows), dtype=bool)
        if not self.params.use_partial_views:
            return z_meas, completed
        cols_list = cols.tolist()
        # Most frames hold no partial view, or one or two: only their matches are visited.
        for j in [j for j, k in enumerate(cols_list) if dets[k].partial is not None]:
            i, view = int(rows[j]), dets[cols_list[j]].partial
            tr = self._tracks[i]
            if not tr.seen_whole:
                continue
            ref = tr.measured_xy
            centre = nearest_centre(view, ref if ref is not None else (float(last_xy[i, 0]), float(last_xy[i, 1])))
            if centre is not None:
                z_meas[j] = centre
                completed[j] = True
        return z_meas, completed

    def _hidden_at_rest(self, side: float) -> np.ndarray:
        """(N,) tracks unseen in the previous frame whose box was still when last seen (slower than
        `still_speed_sides_per_s`). A box last seen held counts: where it is most likely found again
        is where it was held, and the bonus only adds likelihood there."""
        still_mps = self.params.still_speed_sides_per_s * side
        return np.array(
            [
                bool(coasting) and tr.seen_xy is not None and tr.seen_speed_mps <= still_mps
                for tr, coasting in zip(self._tracks, self._coasting.tolist(), strict=True)
            ],
            dtype=bool,
        )

    def _occlusion_holds(
        self, rows: np.ndarray, ratio: np.ndarray, z: np.ndarray, z_centre: np.ndarray, pred: np.ndarray,
        t_ns: int, side: float,
    ) -> np.ndarray | None:
        """(M,) matched track indices, (M,) area ratios to their usual areas, (M,2) detection
        centroids, (M,2) the box centres they measure (`_partial_view_centres`) and (M,2)
        predictions -> (M,2) position each track is held at this frame (NaN: not held), or None when
        no track is held.

        Starts, keeps and ends the tracks' holds (module docstring, rule 2). A rest position is
        a measured centre; whether a view lies within the occlusion bound of one is judged on its
        centroid, which is what the bound bounds (a centre chosen nearest to the held position
        would never leave it while the view still admits it).
        """
        p = self.params
        out = np.full((len(rows), 2), np.nan)
        any_held = False
        # Plain floats: a dozen matched tracks, most of them whole views that need no bound.
        ratios, z_xy, centre_xy = ratio.tolist(), z.tolist(), z_centre.tolist()
        release_ns = p.hold_release_s * NS_PER_S
        break_m = p.hold_break_sides * side
        for m, i in enumerate(rows.tolist()):
            tr = self._tracks[i]
            at_rest = tr.slow_since_ns is not None and t_ns - tr.slow_since_ns >= p.hold_still_s * NS_PER_S
            if not ratios[m] < p.partial_area_frac:
                tr.hold_xy = None
                if at_rest:
                    tr.full_rest_xy = z_centre[m].copy()
                elif tr.full_rest_xy is not None:
                    (cx, cy), (fx, fy) = centre_xy[m], tr.full_rest_xy.tolist()
                    if math.hypot(cx - fx, cy - fy) > break_m:
                        tr.full_rest_xy = None  # it left where it rested
                continue
            bound = side * (occlusion_shift_sides(ratios[m]) + p.partial_margin_sides)
            zx, zy = z_xy[m]
            if tr.hold_xy is None:
                full = tr.full_rest_xy
                if full is not None and math.hypot(zx - full[0], zy - full[1]) <= bound:
                    # Still where it rested when last seen whole: whatever partial views and
                    # coasting did to the track since, the box is there.
                    tr.hold_xy = full.copy()
                elif at_rest:
                    tr.hold_xy = pred[m].copy()
                else:
                    continue
                tr.hold_out_since_ns = None
            hx, hy = tr.hold_xy.tolist()
            offset = math.hypot(zx - hx, zy - hy)
            if offset <= bound:
                tr.hold_out_since_ns = None
            elif tr.hold_out_since_ns is None and offset <= bound + break_m:
                tr.hold_out_since_ns = t_ns
            elif offset > bound + break_m or t_ns - tr.hold_out_since_ns >= release_ns:
                tr.hold_xy = None
                tr.slow_since_ns = None
                tr.full_rest_xy = None
                continue
            out[m] = tr.hold_xy
            any_held = True
        return out if any_held else None

    def _far_from_tracks(self, xy: np.ndarray, color: str, min_sep_m: float) -> bool:
        x, y = float(xy[0]), float(xy[1])
        for tr in self._tracks:
            if tr.color == color:
                tx, ty = tr.filter.kf.x[:2].tolist()
                # same operations as euclidean_distance: sqrt(dx^2 + dy^2)
                if math.sqrt((tx - x) ** 2 + (ty - y) ** 2) < min_sep_m:
                    return False
        return True

    def _birth(self, dets: list[Detection], unmatched: list[int], frame: int, t_ns: int, side: float) -> list[int]:
        assert self._counts is not None
        left = []
        # Larger blobs first: they are the least occluded views of a box.
        for k in sorted(unmatched, key=lambda k: -dets[k].area_px):
            d = dets[k]
            n_have = sum(tr.color == d.color for tr in self._tracks)
            allowed = frame >= self._birth_from_frame.get(d.color, frame)
            xy = np.asarray(d.xy_m, dtype=float)
            if (
                allowed
                and n_have < self._counts.get(d.color, 0)
                and self._far_from_tracks(xy, d.color, self.params.min_birth_sep_sides * side)
            ):
                self._tracks.append(
                    BoxTrack(self._ids.next(), d.color, self._new_filter(xy), t_ns, d.area_px)
                )
            else:
                left.append(k)
        return sorted(left)

    def _feed_candidates(self, dets: list[Detection], unmatched: list[int], t_ns: int, side: float) -> None:
        p = self.params
        far = [
            k
            for k in unmatched
            if self._far_from_tracks(np.asarray(dets[k].xy_m, dtype=float), dets[k].color, p.min_birth_sep_sides * side)
        ]
        if self._candidates and far:
            cand_xy = np.array([c.filter.xy_m for c in self._candidates])
            z = np.array([dets[k].xy_m for k in far], dtype=float)
            dist = euclidean_distance(cand_xy, z)
            cost = np.where(dist <= p.gate_cap_sides * side, dist, np.inf)
            matches, _, un_cols = assign_per_color(
                cost, [c.color for c in self._candidates], [dets[k].color for k in far]
            )
            for i, j in matches:
                d = dets[far[j]]
                self._candidates[i].update(np.asarray(d.xy_m, dtype=float), d.area_px, t_ns)
            far = [far[j] for j in un_cols]
        for k in far:
            d = dets[k]
            self._candidates.append(
                _Candidate(d.color, self._new_filter(np.asarray(d.xy_m, dtype=float)), t_ns, d.area_px)
            )
        self._candidates = [c for c in self._candidates if (t_ns - c.t_last_ns) / NS_PER_S <= p.candidate_max_gap_s]

    def _could_reach(self, tr: BoxTrack, c: _Candidate) -> bool:
        """Whether lost track `tr` could be candidate `c`: boxes are not pushed faster than
        `reacquire_speed_mps`, so an extra box that showed while another was hidden is not that one."""
        unseen_s = (c.t_first_ns - tr.last_seen_ns) / NS_PER_S
        reach_m = self.params.reacquire_speed_mps * unseen_s + self.params.gate_cap_sides * self.box_side_m
        return float(np.linalg.norm(tr.filter.xy_m - c.filter.xy_m)) <= reach_m

    def _promote_candidates(self, t_ns: int) -> None:
        p = self.params
        assert self._counts is not None
        keep = []
        for c in self._candidates:
            age = c.age_s(t_ns)
            steady = c.hits / c.frames >= p.candidate_hit_frac
            if not steady or age < p.candidate_confirm_s:
                keep.append(c)
                continue
            xy = c.filter.xy_m
            lost = [
                tr
                for tr in self._tracks
                if tr.color == c.color and not tr.visible and tr.last_seen_ns < c.t_first_ns
                and self._could_reach(tr, c)
            ]
            if lost:
                nearest = min(lost, key=lambda tr: float(np.linalg.norm(tr.filter.xy_m - xy)))
                nearest.filter = c.filter
                nearest.hold_xy = None
                nearest.slow_since_ns = None
                # Where it was at rest, held or measured no longer says anything about it.
                nearest.full_rest_xy = None
                nearest.measured_xy = None
                nearest.seen_xy = c.filter.xy_m.tolist()
                nearest.held_when_seen = False
                nearest.areas.append(c.area_px)
                nearest.last_seen_ns = c.t_last_ns
                nearest.visible = c.seen
            elif age >= p.extra_confirm_s:
                self._tracks.append(BoxTrack(self._ids.next(), c.color, c.filter, c.t_last_ns, c.area_px))
                self._tracks[-1].visible = c.seen
                self._counts[c.color] = self._counts.get(c.color, 0) + 1
            else:
                keep.append(c)
        self._candidates = keep
