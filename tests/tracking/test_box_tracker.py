"""BoxTracker on scripted detection streams with known box trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.records import ArenaCalibration, Detection, Track, s_to_ns
from tracking import box_tracker
from tracking.box_tracker import AreaHistory, BoxTracker, IdCounter, TrackerParams
from tracking.kalman import stack_states

CAL = ArenaCalibration(cx_px=320.0, cy_px=240.0, r_px=200.0, radius_m=1.5)
SIDE_M = 0.15
FULL_AREA_PX = (SIDE_M / CAL.m_per_px) ** 2


def detections(
    t_s: np.ndarray,
    colors: list[str],
    xy_m: np.ndarray,
    *,
    visible_frac: np.ndarray | None = None,
    shift_m: np.ndarray | None = None,
    noise_m: float = 0.015,
    seed: int = 0,
) -> list[list[Detection]]:
    """Per-frame detection lists for boxes at (T,N,2) `xy_m`.

    visible_frac (T,N): visible area fraction, 0 hides the box. shift_m (T,N,2): centroid
    offset added to the measurement (a partly occluded box's blob centroid moves).
    """
    rng = np.random.default_rng(seed)
    T, N, _ = xy_m.shape
    vis = np.ones((T, N)) if visible_frac is None else visible_frac
    shift = np.zeros((T, N, 2)) if shift_m is None else shift_m
    out = []
    for f in range(T):
        dets = []
        for i in range(N):
            if vis[f, i] <= 0:
                continue
            z = xy_m[f, i] + shift[f, i] + rng.normal(0.0, noise_m, 2)
            px = CAL.world_to_px(z)[0]
            dets.append(
                Detection(
                    frame=f,
                    t_ns=s_to_ns(t_s[f]),
                    color=colors[i],
                    xy_px=(float(px[0]), float(px[1])),
                    xy_m=(float(z[0]), float(z[1])),
                    area_px=float(FULL_AREA_PX * vis[f, i] * rng.uniform(0.9, 1.1)),
                )
            )
        rng.shuffle(dets)
        out.append(dets)
    return out


def run(tracker: BoxTracker, t_s: np.ndarray, dets: list[list[Detection]]) -> list[list[Track]]:
    return [tracker.update(d, frame=f, t_ns=s_to_ns(t_s[f])) for f, d in enumerate(dets)]


def id_mapping(tracks: list[Track], colors: list[str], xy_m: np.ndarray) -> dict[int, int]:
    """truth box index -> track id, by nearest same-colour track at the first output frame."""
    mapping = {}
    for i, c in enumerate(colors):
        cand = [t for t in tracks if t.color == c]
        d = [np.hypot(t.xy_m[0] - xy_m[i, 0], t.xy_m[1] - xy_m[i, 1]) for t in cand]
        mapping[i] = cand[int(np.argmin(d))].track_id
    assert len(set(mapping.values())) == len(colors)
    return mapping


def identity_errors(
    out: list[list[Track]], colors: list[str], xy_m: np.ndarray, visible: np.ndarray | None = None
) -> tuple[int, float]:
    """(frames where a box's track is nearer another box than its own, max error on visible frames)."""
    first = next(f for f, tr in enumerate(out) if tr)
    mapping = id_mapping(out[first], colors, xy_m[first])
    errors = 0
    max_err = 0.0
    for f in range(first, len(out)):
        by_id = {t.track_id: t for t in out[f]}
        for i in range(len(colors)):
            t = by_id[mapping[i]]
            d = np.hypot(xy_m[f, :, 0] - t.xy_m[0], xy_m[f, :, 1] - t.xy_m[1])
            same = [j for j in range(len(colors)) if colors[j] == colors[i]]
            if min(same, key=lambda j: d[j]) != i:
                errors += 1
            if visible is None or visible[f, i] > 0:
                max_err = max(max_err, float(d[i]))
    return errors, max_err


def bouncing_paths(n: int, T: int, dt: float, speed: float, seed: int, radius: float = 1.2) -> np.ndarray:
    """(T,n,2) boxes moving at `speed` m/s on straight lines, reflecting inside a disc."""
    rng = np.random.default_rng(seed)
    xy = np.zeros((T, n, 2))
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = np.sqrt(rng.uniform(0, 1, n)) * radius * 0.8
    pos = np.column_stack((rad * np.cos(ang), rad * np.sin(ang)))
    heading = rng.uniform(0, 2 * np.pi, n)
    vel = speed * np.column_stack((np.cos(heading), np.sin(heading)))
    for f in range(T):
        xy[f] = pos
        pos = pos + vel * dt
        out = np.linalg.norm(pos, axis=1) > radius
        vel[out] *= -1.0
    return xy


FPS = 15.0


def test_moving_boxes_keep_ids_and_counts_are_learned_per_colour():
    colors = ["red"] * 3 + ["green"] * 2 + ["blue"] * 4
    T = int(20 * FPS)
    t_s = np.arange(T) / FPS
    xy = bouncing_paths(len(colors), T, 1 / FPS, 0.3, seed=1)
    out = run(BoxTracker(TrackerParams(init_s=2.0)), t_s, detections(t_s, colors, xy, seed=1))
    tracker_out = [tr for tr in out if tr]
    assert all(len(tr) == len(colors) for tr in tracker_out)
    assert [t.track_id for t in tracker_out[-1]] == list(range(len(colors)))
    errors, max_err = identity_errors(out, colors, xy)
    assert errors == 0
    assert max_err < 0.1


def test_counts_learned_despite_a_box_hidden_at_the_start():
    colors = ["red", "red", "green", "blue", "blue", "blue"]
    T = int(6 * FPS)
    t_s = np.arange(T) / FPS
    xy = bouncing_paths(len(colors), T, 1 / FPS, 0.0, seed=2)
    vis = np.ones((T, len(colors)))
    vis[: int(0.4 * FPS), 3] = 0.0
    tracker = BoxTracker(TrackerParams(init_s=2.0))
    out = run(tracker, t_s, detections(t_s, colors, xy, visible_frac=vis, seed=2))
    assert tracker.counts_per_color == {"red": 2, "green": 1, "blue": 3}
    assert len(out[-1]) == 6
    assert identity_errors(out, colors, xy)[0] == 0


def test_counts_are_learned_from_the_first_frame_with_a_box():
    # 3 s of frames with nothing in them (a blank lead-in) before the boxes show: the counts' seconds
    # start at the first detection, so the empty frames do not pull the learned counts down.
    colors = ["red", "red", "green", "blue", "blue", "blue"]
    T, lead = int(7 * FPS), int(3 * FPS)
    t_s = np.arange(T) / FPS
    xy = bouncing_paths(len(colors), T, 1 / FPS, 0.0, seed=2)
    vis = np.ones((T, len(colors)))
    vis[:lead] = 0.0
    tracker = BoxTracker(TrackerParams(init_s=2.0))
    done = [
        step
        for f, d in enumerate(detections(t_s, colors, xy, visible_frac=vis, seed=2))
        for step in tracker.update_frames(d, frame=f, t_ns=s_to_ns(t_s[f]))
    ]
    assert tracker.counts_per_color == {"red": 2, "green": 1, "blue": 3}
    out = [tracks for _, _, tracks in done]
    assert [f for f, _, _ in done] == list(range(T))
    assert not any(out[:lead]) and all(len(tr) == 6 for tr in out[lead:])
    assert identity_errors(out, colors, xy)[0] == 0


def test_a_stream_without_boxes_is_not_held_back_to_its_end():
    from tracking.box_tracker import MAX_LEAD_IN_S

    tracker = BoxTracker(TrackerParams(init_s=2.0))
    n = int((MAX_LEAD_IN_S + 2.0 + 1.0) * FPS)
    done = [len(tracker.update_frames([], frame=f, t_ns=s_to_ns(f / FPS))) for f in range(n)]
    assert sum(done) == n and tracker.counts_per_color == {}
    assert sum(done[: int((MAX_LEAD_IN_S + 2.5) * FPS)]) > 0  # handed back before the stream ends


def test_no_output_before_counts_are_known_then_exact_counts():
    colors = ["red", "green"]
    T = int(4 * FPS)
    t_s = np.arange(T) / FPS
    xy = bouncing_paths(2, T, 1 / FPS, 0.2, seed=3)
    tracker = BoxTracker(TrackerParams(init_s=1.0))
    out = run(tracker, t_s, detections(t_s, colors, xy, seed=3))
    n_init = int(np.ceil(1.0 * FPS))
    assert all(tr == [] for tr in out[:n_init])
    assert all(len(tr) == 2 for tr in out[n_init + 1:])


def test_full_occlusion_of_two_seconds_keeps_the_id():
    colors = ["red", "red", "green"]
    T = int(12 * FPS)
    t_s = np.arange(T) / FPS
    xy = np.zeros((T, 3, 2))
    xy[:, 0] = np.column_stack((-0.6 + 0.1 * t_s, np.zeros(T)))  # slowly pushed, also while hidden
    xy[:, 1] = (0.0, 0.35)
    xy[:, 2] = (0.3, -0.4)
    vis = np.ones((T, 3))
    hidden = (t_s >= 4.0) & (t_s < 6.0)
    vis[hidden, 0] = 0.0
    out = run(BoxTracker(), t_s, detections(t_s, colors, xy, visible_frac=vis, seed=4))
    errors, max_err = identity_errors(out, colors, xy, vis)
    assert errors == 0
    assert max_err < 0.1
    mapping = id_mapping(out[-1], colors, xy[-1])
    during = [next(t for t in out[f] if t.track_id == mapping[0]) for f in np.flatnonzero(hidden)]
    assert not any(t.visible for t in during)
    assert during[-1].pos_std_m > during[0].pos_std_m  # covariance grows while coasting
    after = next(t for t in out[np.flatnonzero(hidden)[-1] + 3] if t.track_id == mapping[0])
    assert after.visible


def test_box_moved_far_while_hidden_is_reacquired_with_its_id():
    colors = ["blue", "blue"]
    T = int(12 * FPS)
    t_s = np.arange(T) / FPS
    xy = np.zeros((T, 2, 2))
    xy[:, 1] = (0.6, 0.6)
    hidden = (t_s >= 4.0) & (t_s < 6.0)
    # pushed 0.7 m at 0.35 m/s while fully hidden by the person
    xy[:, 0, 0] = -0.5 + np.clip((t_s - 4.0) * 0.35, 0.0, 0.7)
    vis = np.ones((T, 2))
    vis[hidden, 0] = 0.0
    tracker = BoxTracker()
    out = run(tracker, t_s, detections(t_s, colors, xy, visible_frac=vis, seed=5))
    assert len(out[-1]) == 2
    assert tracker.counts_per_color == {"blue": 2}
    mapping = id_mapping(out[int(3 * FPS)], colors, xy[int(3 * FPS)])
    last = {t.track_id: t for t in out[-1]}
    assert np.hypot(last[mapping[0]].xy_m[0] - xy[-1, 0, 0], last[mapping[0]].xy_m[1] - xy[-1, 0, 1]) < 0.05
    assert last[mapping[0]].visible


def test_two_same_colour_boxes_passing_close_keep_ids():
    colors = ["green", "green", "red"]
    T = int(10 * FPS)
    t_s = np.arange(T) / FPS
    gap = 1.2 * SIDE_M
    xy = np.zeros((T, 3, 2))
    move = np.clip(t_s - 3.0, 0.0, 5.0) * 0.3
    xy[:, 0] = np.column_stack((-0.75 + move, np.full(T, gap / 2)))
    xy[:, 1] = np.column_stack((0.75 - move, np.full(T, -gap / 2)))
    xy[:, 2] = (0.0, -0.8)
    for seed in range(3):
        out = run(BoxTracker(), t_s, detections(t_s, colors, xy, seed=seed))
        assert identity_errors(out, colors, xy)[0] == 0


def test_partial_occlusion_centroid_shift_does_not_swap_ids():
    colors = ["red", "red"]
    T = int(10 * FPS)
    t_s = np.arange(T) / FPS
    xy = np.zeros((T, 2, 2))
    xy[:, 0] = (0.0, 0.0)
    xy[:, 1] = (1.3 * SIDE_M, 0.0)
    vis = np.ones((T, 2))
    shift = np.zeros((T, 2, 2))
    occl = (t_s >= 3.0) & (t_s < 7.0)
    # The person covers box 0's left part: its blob shrinks and its centroid moves toward box 1.
    vis[occl, 0] = 0.35
    shift[occl, 0, 0] = 0.33 * SIDE_M
    # ... and at times box 1 disappears behind the person entirely.
    vis[(t_s >= 4.0) & (t_s < 5.5), 1] = 0.0
    out = run(BoxTracker(), t_s, detections(t_s, colors, xy, visible_frac=vis, shift_m=shift, seed=6))
    errors, _ = identity_errors(out, colors, xy)
    assert errors == 0
    mapping = id_mapping(out[-1], colors, xy[-1])
    worst = max(
        abs(next(t for t in tr if t.track_id == mapping[0]).xy_m[0]) for tr in out[int(2 * FPS):]
    )
    assert worst < 0.5 * SIDE_M


def test_missed_frames_and_detections_and_irregular_rate():
    colors = ["red", "green", "green", "blue"]
    rng = np.random.default_rng(7)
    dt = rng.uniform(0.03, 0.15, 250)  # irregular frame intervals
    t_s = np.concatenate(([0.0], np.cumsum(dt)))
    T = t_s.shape[0]
    xy = np.zeros((T, 4, 2))
    base = bouncing_paths(4, 2, 0.0, 0.0, seed=7)[0]
    heading = rng.uniform(0, 2 * np.pi, 4)
    for i in range(4):
        v = 0.3 * np.array([np.cos(heading[i]), np.sin(heading[i])]) * (i % 2)
        xy[:, i] = base[i] + np.outer(np.sin(t_s / 3.0) * 3.0, v)  # back and forth
    vis = (rng.uniform(size=(T, 4)) > 0.08).astype(float)  # a missed detection here and there
    out = run(BoxTracker(), t_s, detections(t_s, colors, xy, visible_frac=vis, seed=7))
    errors, max_err = identity_errors(out, colors, xy, vis)
    assert errors == 0
    assert max_err < 0.1


def test_given_counts_emit_from_the_first_frame():
    colors = ["red", "blue", "blue"]
    T = 30
    t_s = np.arange(T) / FPS
    xy = bouncing_paths(3, T, 1 / FPS, 0.2, seed=8)
    tracker = BoxTracker(TrackerParams(counts_per_color={"red": 1, "blue": 2}))
    out = run(tracker, t_s, detections(t_s, colors, xy, seed=8))
    assert all(len(tr) == 3 for tr in out)
    assert tracker.counts_per_color == {"red": 1, "blue": 2}


def still_boxes(duration_s: float, positions: list[tuple[float, float]]):
    """(T,) times, (T,N,2) positions of N boxes standing still, (T,N) visible fractions (all 1)."""
    t_s = np.arange(int(duration_s * FPS)) / FPS
    xy = np.broadcast_to(np.array(positions, dtype=float), (len(t_s), len(positions), 2)).copy()
    return t_s, xy, np.ones((len(t_s), len(positions)))


def test_a_persistent_extra_box_is_added_after_extra_confirm_s():
    colors = ["red", "green", "green"]
    t_s, xy, vis = still_boxes(14.0, [(-0.5, 0.0), (0.5, 0.2), (0.2, -0.6)])
    vis[t_s < 4.0, 2] = 0.0  # a green box out of view during initialisation
    params = TrackerParams(init_s=2.0, extra_confirm_s=3.0)
    tracker = BoxTracker(params)
    out = run(tracker, t_s, detections(t_s, colors, xy, visible_frac=vis, seed=9))
    assert len(out[int(5 * FPS)]) == 2
    assert len(out[-1]) == 3
    assert tracker.counts_per_color == {"red": 1, "green": 2}
    added = {t.track_id for t in out[-1]} - {t.track_id for t in out[int(5 * FPS)]}
    assert added == {2}
    t_added = next(f for f, tr in enumerate(out) if len(tr) == 3)
    assert t_s[t_added] == pytest.approx(4.0 + params.extra_confirm_s, abs=0.3)


def test_id_counter_counts_from_zero():
    ids = IdCounter()
    assert [ids.next() for _ in range(4)] == [0, 1, 2, 3]


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"init_s": 0.0}, "init_s"),
        ({"count_quantile": 1.5}, "count_quantile"),
        ({"counts_per_color": {"red": -1}}, "counts_per_color"),
        ({"counts_per_color": [3]}, "counts_per_color"),
        ({"box_side_m": -0.1}, "box_side_m"),
        ({"gate_cap_sides": 5.0, "max_gate_sides": 4.0}, "max_gate_sides"),
        ({"candidate_confirm_s": 4.0, "extra_confirm_s": 2.0}, "extra_confirm_s"),
        ({"candidate_hit_frac": 0.0}, "candidate_hit_frac"),
        ({"hidden_rest_weight": -0.5}, "hidden_rest_weight"),
        ({"hidden_rest_weight": True}, "hidden_rest_weight"),
        ({"coast_contact_sides": -1.0}, "coast_contact_sides"),
    ],
)
def test_params_are_validated(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        TrackerParams(**kwargs)


@pytest.mark.parametrize("maxlen, quantile", [(128, 0.9), (5, 0.5), (7, 0.25), (3, 1.0)])
def test_area_history_quantile_is_numpys_over_the_window(maxlen, quantile):
    rng = np.random.default_rng(maxlen)
    values = np.round(rng.uniform(50, 150, 400), 1)  # rounded, so equal values occur
    h = AreaHistory(values[0], maxlen=maxlen, quantile=quantile)
    assert h.usual_px == values[0]
    for i, v in enumerate(values[1:], start=2):
        h.append(v)
        window = values[max(0, i - maxlen):i]
        assert list(h) == window.tolist()
        assert h.usual_px == np.quantile(window, quantile)


class _PerBoxBank:
    """The `FilterBank` interface on per-box filterpy steps: the reference for the batched maths."""

    def __init__(self, model) -> None:
        self.filters = []

    def bind(self, filters) -> None:
        self.filters = list(filters)

    @property
    def X(self):
        return stack_states(self.filters)[0]

    @property
    def P(self):
        return stack_states(self.filters)[1]

    def predict(self, dt_s, coasting):
        for f, c in zip(self.filters, coasting, strict=True):
            f.predict(dt_s, coasting=bool(c))
        return stack_states(self.filters)

    def update(self, rows, z, std):
        picked = [self.filters[i] for i in np.asarray(rows).tolist()]
        for f, zi, si in zip(picked, z, std, strict=True):
            f.update(zi, meas_std_m=float(si))
        return stack_states(picked)


def test_batched_filter_steps_give_the_tracks_of_per_box_filterpy_steps(monkeypatch):
    colors = ["red", "red", "green", "blue", "blue"]
    rng = np.random.default_rng(11)
    t_s = np.concatenate(([0.0], np.cumsum(rng.uniform(0.04, 0.12, 180))))
    T = len(t_s)
    xy = bouncing_paths(len(colors), T, 0.07, 0.25, seed=11)
    vis = (rng.uniform(size=(T, len(colors))) > 0.1).astype(float)
    vis[60:90, 0] = 0.0  # a long occlusion: coasting, the cap, a candidate
    dets = detections(t_s, colors, xy, visible_frac=vis, seed=11)
    batched = run(BoxTracker(), t_s, dets)
    monkeypatch.setattr(box_tracker, "FilterBank", _PerBoxBank)
    single = run(BoxTracker(), t_s, dets)
    assert len(batched) == len(single) and any(batched)
    for a, b in zip(batched, single, strict=True):
        assert [(t.track_id, t.color, t.visible) for t in a] == [(t.track_id, t.color, t.visible) for t in b]
        for ta, tb in zip(a, b, strict=True):
            assert ta.xy_m == pytest.approx(tb.xy_m, abs=1e-9)
            assert ta.v_mps == pytest.approx(tb.v_mps, abs=1e-9)
            assert ta.pos_std_m == pytest.approx(tb.pos_std_m, abs=1e-9)


def test_detection_clusters_chain_same_colour_neighbours_only():
    xy = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.5, 0.0], [0.05, 0.0]])
    labels = box_tracker.detection_clusters(xy, ["red", "red", "red", "red", "blue"], link_m=0.12)
    # 0-1-2 chained although 0 and 2 are 0.2 apart; 3 alone; blue never joins red.
    assert labels.tolist() == [0, 0, 0, 3, 4]


@pytest.mark.parametrize(
    "track_xy, det_xy, want",
    [
        # three still boxes in a row seen as a blob split in two: both centres are ambiguous
        ([[0.0, 0.0], [0.15, 0.0], [0.30, 0.0]], [[0.075, 0.0], [0.225, 0.0]], [True, True]),
        # the same row correctly split in three: nothing ambiguous
        ([[0.0, 0.0], [0.15, 0.0], [0.30, 0.0]], [[0.0, 0.0], [0.15, 0.0], [0.30, 0.0]], [False, False, False]),
        # a lone box far from the others
        ([[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0]], [False]),
    ],
)
def test_ambiguous_detections_when_a_cluster_covers_more_tracks_than_parts(track_xy, det_xy, want):
    from tracking.association import euclidean_distance

    dist = euclidean_distance(np.array(track_xy), np.array(det_xy))
    got = box_tracker.ambiguous_detections(
        dist, ["red"] * len(track_xy), np.array(det_xy), ["red"] * len(det_xy), link_m=1.25 * 0.15, reach_m=0.15
    )
    assert got.tolist() == want


def _three_still_boxes_seen_as_two_parts(part_area: float):
    """Three touching still blue boxes; for 3 s (4-7 s) the blob is split in two centres between
    them, each part `part_area` single-box areas. -> (rest (3,2), per-frame tracks, merged (T,) bool)."""
    fps = 15.0
    t = np.arange(0, 10.0, 1 / fps)
    rest = np.array([[0.0, 0.0], [SIDE_M, 0.0], [2 * SIDE_M, 0.0]])
    xy = np.broadcast_to(rest, (len(t), 3, 2)).copy()
    dets = detections(t, ["blue"] * 3, xy, noise_m=0.005, seed=3)
    merged = (t >= 4.0) & (t < 7.0)
    for f in np.flatnonzero(merged):
        parts = [(0.5 * SIDE_M, 0.0), (1.5 * SIDE_M, 0.0)]
        dets[f] = [
            Detection(frame=int(f), t_ns=s_to_ns(t[f]), color="blue", xy_px=tuple(CAL.world_to_px(p)[0]),
                      xy_m=p, area_px=part_area * FULL_AREA_PX)
            for p in parts
        ]
    tracker = BoxTracker(TrackerParams(counts_per_color={"blue": 3}, box_side_m=SIDE_M))
    return rest, [tracker.update(d, frame=f, t_ns=s_to_ns(t[f])) for f, d in enumerate(dets)], merged


def test_still_boxes_keep_ids_when_their_merged_blob_is_split_between_them():
    """Three touching still boxes; for 3 s the middle one is half hidden and the blob is split in
    two centres between boxes. No track may move toward a neighbour or swap."""
    rest, out, _ = _three_still_boxes_seen_as_two_parts(1.1)
    owner = {}
    for f, tracks in enumerate(out):
        for tr in tracks:
            d = np.linalg.norm(rest - np.array(tr.xy_m), axis=1)
            assert d.min() < 0.25 * SIDE_M, (f, tr)
            owner.setdefault(tr.track_id, int(np.argmin(d)))
            assert owner[tr.track_id] == int(np.argmin(d))


def _merged_pass(t_s: np.ndarray, xy: np.ndarray, merged: np.ndarray, visible_b: float) -> list[list[Detection]]:
    """Detections of two green boxes at (T,2,2) `xy`; on `merged` frames one blob centre instead.

    The merged blob is box 0 whole plus the `visible_b` fraction of box 1 that the pusher's
    hand leaves in view: one part, at the area-weighted centroid of the two squares.
    """
    dets = detections(t_s, ["green", "green"], xy, noise_m=0.004, seed=11)
    for f in np.flatnonzero(merged):
        p = (xy[f, 0] + visible_b * xy[f, 1]) / (1.0 + visible_b)
        dets[f] = [Detection(frame=int(f), t_ns=s_to_ns(t_s[f]), color="green",
                             xy_px=tuple(float(v) for v in CAL.world_to_px(p)[0]),
                             xy_m=(float(p[0]), float(p[1])), area_px=(1.0 + visible_b) * FULL_AREA_PX)]
    return dets


@pytest.mark.parametrize("visible_b", [0.3, 0.45])
def test_box_pushed_past_a_still_neighbour_is_followed_through_their_merged_blob(visible_b):
    """A box pushed at 0.2 m/s along a still same-colour box, touching it: for the ~1.6 s their
    squares overlap sideways the pair is one blob split into one part, its centre near the
    still box. Neither track takes that centre: the still box's track stays put, the pushed
    box's track coasts and takes its box back as soon as the blob is resolved; no swap."""
    T = int(10 * FPS)
    t_s = np.arange(T) / FPS
    xy = np.zeros((T, 2, 2))
    xb = -4 * SIDE_M + 0.2 * np.clip(t_s - 2.0, 0.0, 6.0)
    xy[:, 1] = np.column_stack((xb, np.full(T, 1.05 * SIDE_M)))
    merged = np.abs(xb) < 1.05 * SIDE_M
    assert merged.sum() > FPS
    dets = _merged_pass(t_s, xy, merged, visible_b)
    out = run(BoxTracker(TrackerParams(counts_per_color={"green": 2}, box_side_m=SIDE_M)), t_s, dets)
    mapping = id_mapping(out[0], ["green", "green"], xy[0])
    track_xy = np.array([[next(t for t in tr if t.track_id == mapping[i]).xy_m for i in range(2)]
                         for tr in out])  # (T,2,2): box i's track
    err = np.linalg.norm(track_xy - xy, axis=2)  # (T,2)
    # each track nearest its own box whenever the boxes are seen apart
    to_other = np.linalg.norm(track_xy - xy[:, ::-1], axis=2)
    assert (err[~merged] < to_other[~merged]).all()
    assert err[:, 0].max() < 0.25 * SIDE_M
    assert err[~merged, 1].max() < 0.5 * SIDE_M
    assert err[-int(FPS):, 1].max() < 0.1 * SIDE_M


@pytest.mark.parametrize(
    "areas, want",
    [
        # three boxes of usual area 100 merged into two parts that add up to 0.8 of them
        ([120.0, 120.0], [True, True, True, False]),
        # the same blob with about a box's worth hidden
        ([80.0, 70.0], [False, False, False, False]),
    ],
)
def test_clusters_in_view_compares_the_cluster_area_with_the_boxes_it_covers(areas, want):
    det_xy = np.array([[0.075, 0.0], [0.225, 0.0], [1.0, 0.0]])
    covered = np.array([[1, 1, 0], [1, 1, 0], [1, 1, 0], [0, 0, 1]], dtype=bool)  # (N,K)
    got = box_tracker.clusters_in_view(
        covered, np.full(4, 100.0), det_xy, np.array(["red"] * 3), np.array([*areas, 100.0]),
        np.array([True, True, False]), link_m=0.2, min_area_frac=0.75,
    )
    assert got.tolist() == want


@pytest.mark.parametrize("part_area, in_view", [(1.3, True), (0.7, False)])
def test_still_boxes_in_a_merged_blob_are_visible_only_while_the_blob_shows_them_all(part_area, in_view):
    """Three touching still boxes seen for 3 s as two centres between them: tracks hold their
    positions, and are reported visible when the two parts add up to nearly three boxes
    (merged, in view), hidden when a box's worth of the blob is missing (occluded)."""
    rest, out, merged = _three_still_boxes_seen_as_two_parts(part_area)
    for f in np.flatnonzero(merged):
        assert len(out[f]) == 3
        for tr in out[f]:
            assert tr.visible == in_view, (f, tr)
            assert np.linalg.norm(rest - np.array(tr.xy_m), axis=1).min() < 0.25 * SIDE_M
    assert all(tr.visible for tr in out[-1])


def test_an_extra_box_that_shows_while_another_is_hidden_does_not_take_its_id():
    # Green box 1 is hidden by the person from 5 s to 11 s; from 5.1 s an extra green box (out of view
    # during initialisation) shows 1.1 m away. The hidden box could not have got there in 0.1 s, so
    # the extra box becomes a new track and the hidden one keeps its id where it stood.
    colors = ["red", "green", "green"]
    t_s, xy, vis = still_boxes(16.0, [(-0.5, 0.0), (0.5, 0.2), (-0.3, -0.6)])
    vis[t_s < 5.1, 2] = 0.0
    vis[(t_s >= 5.0) & (t_s < 11.0), 1] = 0.0
    params = TrackerParams(init_s=2.0, extra_confirm_s=3.0)
    tracker = BoxTracker(params)
    out = run(tracker, t_s, detections(t_s, colors, xy, visible_frac=vis, seed=4))
    before = id_mapping(out[int(4 * FPS)], colors[:2], xy[int(4 * FPS), :2])
    last = {t.track_id: t for t in out[-1]}
    assert tracker.counts_per_color == {"red": 1, "green": 2}
    assert np.hypot(*np.subtract(last[before[1]].xy_m, xy[-1, 1])) < 0.05  # box 1 kept its id
    (added,) = set(last) - set(before.values())
    assert np.hypot(*np.subtract(last[added].xy_m, xy[-1, 2])) < 0.05


def _two_hidden_still_boxes(params: TrackerParams) -> tuple[int, float]:
    # Two green boxes at rest 1.2 sides apart; the person covers box 0 from 4.0 s and box 1 from
    # 6.3 s, then steps off box 0 first: from 8.6 s a third of it shows, its centroid 4 cm off its
    # centre across the line between the boxes, and box 1 shows again at 8.7 s.
    colors = ["red", "green", "green"]
    t_s, xy, vis = still_boxes(12.0, [(-0.6, 0.3), (0.30, -0.40), (0.30 + 1.2 * SIDE_M, -0.40)])
    hidden0 = (t_s >= 4.0) & (t_s < 8.6)
    vis[hidden0, 1] = 0.0
    vis[(t_s >= 6.3) & (t_s < 8.7), 2] = 0.0
    partial0 = (t_s >= 8.6) & (t_s < 10.0)
    vis[partial0, 1] = 0.35
    shift = np.zeros_like(xy)
    shift[partial0, 1] = (0.0, 0.04)
    tracker = BoxTracker(params)
    out = run(tracker, t_s, detections(t_s, colors, xy, visible_frac=vis, shift_m=shift, noise_m=0.005, seed=3))
    return identity_errors(out, colors, xy, visible=vis)


def test_a_box_seen_again_after_a_long_cover_is_not_taken_by_a_neighbour_hidden_for_less_time():
    # Both tracks coast with covariances grown as for boxes that may be pushed while hidden; box 0's,
    # hidden longer, is the wider, and by the likelihood of the motion model alone box 1's track
    # takes box 0's detection 18 cm from where box 1 stands (`hidden_rest_weight` = 0: ids swap).
    errors, max_err = _two_hidden_still_boxes(TrackerParams(init_s=2.0))
    assert errors == 0
    assert max_err < 0.08
    errors, _ = _two_hidden_still_boxes(TrackerParams(init_s=2.0, hidden_rest_weight=0.0))
    assert errors > 0  # the scene is a real test: without the term the ids swap


def test_rest_bonus_cost_prefers_the_track_whose_box_stood_by_the_detection():
    from tracking.association import rest_bonus_cost, track_detection_costs

    # The two coasting tracks of a rendered scene where the motion model alone swapped identities:
    # stds 28 and 20 cm after 4.7 and 2.3 s hidden, the detection 5.4 and 21.8 cm away.
    pred = np.array([[0.0, 0.0], [0.211, 0.0]])
    cov = np.stack([np.eye(2) * 0.28**2, np.eye(2) * 0.203**2])
    det = np.array([[0.0, 0.054]])
    meas = np.full((2, 1), 0.04)
    cost, _, _ = track_detection_costs(pred, cov, meas, det)
    assert cost[1, 0] < cost[0, 0]  # the motion model alone: the narrower, farther track wins
    # Where the boxes stood when last seen (the predictions have drifted a little since).
    rest_xy = pred + np.array([[0.01, -0.01], [-0.01, 0.0]])
    bonus = rest_bonus_cost(cost, rest_xy, meas, det, rest_weight=0.5)
    assert bonus[0, 0] < bonus[1, 0]
    # The same detection seen as track 1's box standing still: then track 1 wins.
    swapped = rest_bonus_cost(cost, rest_xy[::-1], meas, det, rest_weight=0.5)
    assert swapped[1, 0] < swapped[0, 0]
    np.testing.assert_array_equal(rest_bonus_cost(cost, rest_xy, meas, det, rest_weight=0.0), cost)
    # Far from where the box stood, the cost is the motion model's.
    far = np.array([[2.0, 0.0]])
    cost_far, _, _ = track_detection_costs(pred, cov, meas, far)
    np.testing.assert_allclose(rest_bonus_cost(cost_far, rest_xy, meas, far, rest_weight=0.5), cost_far, rtol=1e-12)


def _box_covered_by_degrees(tracker_module) -> float:
    # A box at rest that the person, pushing its neighbour, covers by degrees: views at 97, 93 and
    # 87 % of its area whose centroids drift 1.5 cm (the arm arriving: above the partial-view
    # threshold, yet they raise the filtered speed past the rest speed), then half of it, the
    # centroid 5 cm off, for 3 s. Returns the largest error of its track while covered.
    colors = ["red", "green"]
    t_s, xy, vis = still_boxes(12.0, [(-0.5, 0.2), (0.3, -0.3)])
    shift = np.zeros_like(xy)
    ramp = (t_s >= 5.0) & (t_s < 5.4)
    frac = np.linspace(0.97, 0.87, int(ramp.sum()))
    vis[ramp, 1] = frac
    shift[ramp, 1, 0] = np.linspace(0.0, 0.015, int(ramp.sum()))
    cover = (t_s >= 5.4) & (t_s < 8.4)
    vis[cover, 1] = 0.5
    shift[cover, 1, 0] = np.minimum(0.015 + (t_s[cover] - 5.4) * 0.1, 0.05)
    tracker = tracker_module.BoxTracker(tracker_module.TrackerParams(init_s=2.0))
    out = run(tracker, t_s, detections(t_s, colors, xy, visible_frac=vis, shift_m=shift, noise_m=0.002, seed=5))
    track_id = id_mapping(out[int(4 * FPS)], colors, xy[int(4 * FPS)])[1]
    err = [np.hypot(*np.subtract(next(t for t in out[f] if t.track_id == track_id).xy_m, xy[f, 1]))
           for f in np.flatnonzero(cover)]
    return float(max(err))


def test_a_box_at_rest_covered_by_degrees_is_held_where_it_stood():
    # The near-whole views before the cover do not show that the box left where it rested (they lie
    # within `hold_break_sides` of it), so the half views that follow are held there; the track
    # following them would drift 5 cm, which push detection reads as a push.
    assert _box_covered_by_degrees(box_tracker) < 0.015


def _box_pushed_out_of_a_merged_blob(tracker_module) -> np.ndarray:
    # Green box A at rest beside green box B; the person's arm covers A by degrees (held: a box at
    # rest under partial cover), then A's half view merges with B's into one blob split into one
    # part (both tracks wait, covered), and inside it the person starts pushing A away from B at
    # 0.2 m/s. A shows alone from 6.4 s, B from 7.4 s. Returns the error of A's track (T,).
    t_s = np.arange(int(9.0 * FPS)) / FPS
    a0, b = np.array([0.3, -0.2]), np.array([0.3 + 1.05 * SIDE_M, -0.2])
    a = np.repeat(a0[None], len(t_s), axis=0)
    a[:, 1] -= 0.2 * np.clip(t_s - 5.4, 0.0, None)
    red = np.array([-0.6, 0.4])
    out_dets = []
    for f, t in enumerate(t_s):

        def det(xy, frac, color="green", frame=f, t_ns=s_to_ns(t)):  # noqa: B008 (bound per frame)
            px = CAL.world_to_px(np.asarray(xy))[0]
            return Detection(frame, t_ns, color, (float(px[0]), float(px[1])), (float(xy[0]), float(xy[1])),
                             float(FULL_AREA_PX * frac))

        dets = [det(red, 1.0, "red")]
        if t < 4.0:
            dets += [det(a[f], 1.0), det(b, 1.0)]
        elif t < 4.4:  # the arm arrives: near-whole views, the centroid drifting off the arm
            k = (t - 4.0) / 0.4
            dets += [det(a[f] + (0.0, -0.015 * k), 0.97 - 0.1 * k), det(b, 1.0)]
        elif t < 5.0:  # half of A in view
            dets += [det(a[f] + (0.0, -0.03), 0.5), det(b, 1.0)]
        elif t < 6.4:  # A's half view and half-covered B seen as one blob
            dets += [det(0.5 * (a[f] + b), 1.1)]
        elif t < 7.4:
            dets += [det(a[f], 1.0)]
        else:
            dets += [det(a[f], 1.0), det(b, 1.0)]
        out_dets.append(dets)
    tracker = tracker_module.BoxTracker(tracker_module.TrackerParams(init_s=2.0, box_side_m=SIDE_M))
    out = run(tracker, t_s, out_dets)
    first = int(3 * FPS)
    track_a = min((t for t in out[first] if t.color == "green"), key=lambda t: np.hypot(*np.subtract(t.xy_m, a0)))
    err = np.full(len(t_s), np.nan)  # no tracks before the counts are learned
    for f, tracks in enumerate(out):
        for tr in tracks:
            if tr.track_id == track_a.track_id:
                err[f] = np.hypot(*np.subtract(tr.xy_m, a[f]))
    return err


def test_a_held_box_pushed_out_of_a_merged_blob_is_followed():
    # Held under the arm, the box is at rest, but the person is at it: inside the merged blob its
    # track is not kept confident as a still box's is, so its gate opens to follow the push.
    err = _box_pushed_out_of_a_merged_blob(box_tracker)
    t_s = np.arange(len(err)) / FPS
    # From its second frame in view (a confident still track's gate misses it for ~0.4 s, until
    # the far detection re-acquires it as a candidate).
    assert err[t_s >= 6.45].max() < 0.5 * SIDE_M
