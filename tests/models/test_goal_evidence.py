"""Goal evidence: completion tests on hand-built layouts and the "left a finished goal" event."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from models.goal_evidence import (
    EVIDENCE_NAMES,
    GOALS,
    GoalEvidence,
    Thresholds,
    _nearest_d2,
    _nearest_d2_arg,
    _Neighbours,
    complete_flags,
    complete_goals,
    completion,
    group_fraction,
    line_fraction,
)
from pipeline.records import NS_PER_S, ActivePush, PushEvent, SceneSnapshot

TH = Thresholds(eps_group_r=0.30, eps_wall_r=0.15, eps_line_r=0.09)
SIDE_R = 0.14  # a mid-sized box side, arena radii


def _line(n: int, spacing: float = 1.08 * SIDE_R, angle: float = 0.7, offset: float = 0.2):
    u = np.array([math.cos(angle), math.sin(angle)])
    normal = np.array([-u[1], u[0]])
    t = (np.arange(n) - 0.5 * (n - 1)) * spacing
    return offset * normal + t[:, None] * u


def _groups(pitch_sides: float = 1.04, radius: float = 0.5):
    """Three 2x2 grids of one colour each, 120 degrees apart at `radius`, neighbours' centres
    `pitch_sides` box sides apart."""
    xy, cs = [], []
    for c in range(3):
        phi = 2 * math.pi * c / 3
        centre = radius * np.array([math.cos(phi), math.sin(phi)])
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            xy.append(centre + pitch_sides * SIDE_R * np.array([dx - 0.5, dy - 0.5]))
            cs.append(c)
    return np.array(xy), cs


def _wall(n: int):
    phi = 2 * math.pi * np.arange(n) / n + 0.3
    return (1.0 - 0.6 * SIDE_R) * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def _frac(xy, cs):
    return dict(zip(GOALS, completion(xy[:, 0].tolist(), xy[:, 1].tolist(), cs, TH), strict=True))


def test_each_finished_layout_completes_its_goal_only():
    cs_line = [0, 1, 2] * 4
    line = _frac(_line(12), cs_line)
    assert line["to-line"] == 1.0 and line["to-wall"] < 1.0 and line["to-groups"] < 1.0
    wall = _frac(_wall(12), cs_line)
    assert wall["to-wall"] == 1.0 and wall["to-line"] < 1.0 and wall["to-groups"] < 1.0
    xy, cs = _groups()
    groups = _frac(xy, cs)
    assert groups["to-groups"] == 1.0 and groups["to-line"] < 1.0 and groups["to-wall"] < 1.0


def test_line_with_colours_in_runs_is_not_read_as_groups():
    # Like colours next to each other along a line are connected, but their nearest unlike box is as
    # close as their nearest like box: not a set-apart group.
    xy = _line(9)
    cs = [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert group_fraction(xy[:, 0].tolist(), xy[:, 1].tolist(), cs, TH) < 1.0


# The thresholds in box sides as the features size them: tight 1.3 sides, loose 1.4 x that with the other
# colours three times as far as the like neighbour.
TH_SIDES = Thresholds(eps_group_r=1.3 * SIDE_R, eps_wall_r=0.15, eps_line_r=0.09)
TH_LOOSE = dataclasses.replace(TH_SIDES, eps_loose_group_r=1.4 * 1.3 * SIDE_R, loose_separation=3.0)


def _groups_complete(xy, cs, th) -> bool:
    xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
    flags = complete_flags(xs, ys, cs, th)
    assert complete_goals(completion(xs, ys, cs, th)) == flags
    return flags[GOALS.index("to-groups")] == 1.0


def test_groups_with_gaps_between_their_boxes_complete_only_with_the_loose_tier():
    gapped = _groups(pitch_sides=1.5, radius=0.6)  # other colours 3.6 times as far as the like neighbour
    assert not _groups_complete(*gapped, TH_SIDES)
    assert _groups_complete(*gapped, TH_LOOSE)
    assert _groups_complete(*_groups(), TH_SIDES) and _groups_complete(*_groups(), TH_LOOSE)
    # Past the loose link (1.82 sides) the colours fall apart again (other colours 3.2 times as far).
    assert not _groups_complete(*_groups(pitch_sides=1.9, radius=0.7), TH_LOOSE)


def test_loose_tier_needs_the_other_colours_far_away():
    # A line sorted by colour, 1.5 sides between centres: the run ends have a box of another colour
    # one slot away, so it is no group however loose the link.
    xy = _line(9, spacing=1.5 * SIDE_R)
    cs = [0] * 3 + [1] * 3 + [2] * 3
    assert not _groups_complete(xy, cs, TH_LOOSE)
    # Loose groups closer together: the nearest other colour 2.4 times as far as the like neighbour
    # (3.6 at radius 0.6 above).
    assert not _groups_complete(*_groups(pitch_sides=1.5, radius=0.45), TH_LOOSE)
    assert _groups_complete(*_groups(pitch_sides=1.04, radius=0.45), TH_LOOSE)  # tight groups there still are


TH_EVEN = dataclasses.replace(TH_LOOSE, even_separation=2.5, even_spread=1.25)


def _unlike_over_like(xy, cs):
    """Smallest ratio over boxes of the nearest unlike to the nearest like distance."""
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    cs = np.asarray(cs)
    return min(d[i, cs != cs[i]].min() / d[i, cs == cs[i]].min() for i in range(len(cs)))


def test_evenly_gapped_groups_complete_with_the_even_ratio():
    # Groups with even 1.5-side gaps, the other colours 2.7 times as far: under the loose tier's 3,
    # over the even layout's 2.5.
    xy, cs = _groups(pitch_sides=1.5, radius=0.49)
    assert 2.5 < _unlike_over_like(xy, cs) < 3.0
    assert not _groups_complete(xy, cs, TH_LOOSE)
    assert _groups_complete(xy, cs, TH_EVEN)
    assert group_fraction(xy[:, 0].tolist(), xy[:, 1].tolist(), cs, TH_EVEN) == 1.0
    # Closer still (2.4 times): no group at either ratio.
    assert not _groups_complete(*_groups(pitch_sides=1.5, radius=0.45), TH_EVEN)


def test_a_box_on_its_way_into_a_tight_group_needs_the_uneven_ratio():
    # Tight groups (1.04 sides), one box still 1.6 sides from its group's nearest box: the layout is
    # uneven (1.6 > 1.25 x 1.04), so its loose link needs the other colours 3 times as far.
    xy, cs = _groups(pitch_sides=1.04, radius=0.36)
    out = np.array([0.49, 0.49]) * SIDE_R
    xy[3] += out  # the top right box of the first grid, 1.6 sides from its nearest like box
    assert 2.5 < _unlike_over_like(xy, cs) < 3.0
    assert not _groups_complete(xy, cs, TH_EVEN) and not _groups_complete(xy, cs, TH_LOOSE)
    assert _groups_complete(xy, cs, dataclasses.replace(TH_LOOSE, loose_separation=2.5))  # 2.5 for any layout
    xy[3] -= out  # pushed home: complete at every tier
    assert _groups_complete(xy, cs, TH_EVEN) and _groups_complete(xy, cs, TH_SIDES)


def test_the_even_ratio_off_changes_nothing():
    rng = np.random.default_rng(10)
    off = dataclasses.replace(TH_LOOSE, even_separation=0.0)
    at_loose = dataclasses.replace(TH_LOOSE, even_separation=TH_LOOSE.loose_separation)
    for xy, cs in _layouts(rng):
        xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
        assert completion(xs, ys, cs, at_loose) == completion(xs, ys, cs, off) == completion(xs, ys, cs, TH_LOOSE)
        assert complete_flags(xs, ys, cs, at_loose) == complete_flags(xs, ys, cs, off)


def test_a_loose_link_with_another_colour_in_its_gap_does_not_join():
    # Two tight red pairs 1.6 sides apart (within the loose link), a blue pair over the gap 2.2 sides
    # from both ends: every box passes its own test (own colour one side away, the other colour more
    # than 1.5 times as far), yet red is two groups.
    sides = [(0.0, 0.0), (1.0, 0.0), (2.6, 0.0), (3.6, 0.0), (1.8, 2.0), (1.8, 3.0)]
    xy = np.array(sides) * SIDE_R - np.array([0.25, 0.0])
    cs = [0, 0, 0, 0, 1, 1]
    assert not _groups_complete(xy, cs, TH_LOOSE)
    xy_clear = xy.copy()
    xy_clear[4:] = (np.array([(1.3, -6.0), (2.3, -6.0)])) * SIDE_R - np.array([0.25, 0.0])  # 6 sides off
    assert _groups_complete(xy_clear, cs, TH_LOOSE) and not _groups_complete(xy_clear, cs, TH_SIDES)


def test_loose_tier_at_the_tight_link_changes_nothing():
    rng = np.random.default_rng(9)
    off = dataclasses.replace(TH_SIDES, eps_loose_group_r=0.0)
    at_tight = dataclasses.replace(TH_SIDES, eps_loose_group_r=TH_SIDES.eps_group_r, loose_separation=3.0)
    for xy, cs in _layouts(rng):
        xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
        assert completion(xs, ys, cs, at_tight) == completion(xs, ys, cs, off)
        assert complete_flags(xs, ys, cs, at_tight) == complete_flags(xs, ys, cs, off)


def test_line_fraction_is_robust_to_one_box_off_the_line():
    xy = _line(11)
    xs, ys = xy[:, 0].tolist() + [-0.2], xy[:, 1].tolist() + [0.7]
    assert line_fraction(xs, ys, TH.eps_line_r) == pytest.approx(11 / 12)


@pytest.mark.parametrize("n", [0, 1, 2])
def test_line_fraction_needs_three_points(n):
    assert line_fraction([0.1 * k for k in range(n)], [0.0] * n, TH.eps_line_r) == 0.0


def _snap(t_s: float, xy, colors, pushes=(), active=()):
    return SceneSnapshot(
        t_ns=int(t_s * NS_PER_S),
        track_ids=tuple(range(len(xy))),
        colors=tuple(colors),
        xy_m=np.asarray(xy, dtype=float),
        v_mps=np.zeros((len(xy), 2)),
        pushes=tuple(pushes),
        active=tuple(active),
        arena_radius_m=1.0,
    )


def _step(ev: GoalEvidence, snap: SceneSnapshot) -> dict[str, float]:
    xy = np.asarray(snap.xy_m)
    cs = [("red", "green", "blue").index(c) for c in snap.colors]
    values = ev.step(snap, xy[:, 0].tolist(), xy[:, 1].tolist(), cs)
    assert len(values) == len(EVIDENCE_NAMES) and all(math.isfinite(v) for v in values)
    return dict(zip(EVIDENCE_NAMES, values, strict=True))


def test_pushing_a_box_off_the_wall_records_leaving_to_wall_and_it_persists():
    colors = ["red", "green", "blue"] * 3
    xy = _wall(9)
    ev = GoalEvidence(TH, fade_done=False)
    before = _step(ev, _snap(0.0, xy, colors))
    assert before["e_frac_to-wall"] == 1.0 and before["e_left_to-wall"] == 0.0
    moved = xy.copy()
    moved[0] = 0.4 * xy[0]  # box 0 pushed well inside
    push = ActivePush(0, "red", int(0.5 * NS_PER_S), tuple(xy[0]), tuple(moved[0]), (-0.2, 0.0))
    during = _step(ev, _snap(1.0, moved, colors, active=[push]))
    assert during["e_left_to-wall"] == 1.0 and during["e_push_left_to-wall"] == 1.0
    assert during["e_push_active"] == 1.0 and during["e_push_wall_gain_r"] < 0.0
    done = PushEvent(0, "red", int(0.5 * NS_PER_S), int(1.2 * NS_PER_S), tuple(xy[0]), tuple(moved[0]))
    later = _step(ev, _snap(3.0, moved, colors, pushes=[done]))
    assert later["e_left_to-wall"] == 1.0 and later["e_push_active"] == 0.0
    assert later["e_left_to-line"] == 0.0 and later["e_left_to-groups"] == 0.0


def test_an_adjustment_that_keeps_the_goal_finished_leaves_nothing():
    colors = ["red", "green", "blue"] * 3
    xy = _wall(9)
    nudged = xy.copy()
    nudged[0] = 1.02 * xy[0]  # still by the wall
    ev = GoalEvidence(TH, fade_done=False)
    _step(ev, _snap(0.0, xy, colors))
    done = PushEvent(0, "red", int(0.2 * NS_PER_S), int(0.4 * NS_PER_S), tuple(xy[0]), tuple(nudged[0]))
    out = _step(ev, _snap(1.0, nudged, colors, pushes=[done]))
    assert out["e_left_to-wall"] == 0.0 and out["e_push_left_to-wall"] == 0.0


def test_time_going_back_resets_the_record():
    colors = ["red", "green", "blue"] * 3
    xy = _wall(9)
    moved = xy.copy()
    moved[0] = 0.4 * xy[0]
    ev = GoalEvidence(TH, fade_done=False)
    _step(ev, _snap(0.0, xy, colors))
    done = PushEvent(0, "red", int(0.5 * NS_PER_S), int(1.2 * NS_PER_S), tuple(xy[0]), tuple(moved[0]))
    assert _step(ev, _snap(2.0, moved, colors, pushes=[done]))["e_left_to-wall"] == 1.0
    assert _step(ev, _snap(0.0, xy, colors))["e_left_to-wall"] == 0.0


def test_completion_onset_then_a_new_push_marks_the_finished_goal_gone():
    colors = ["red", "green", "blue"] * 3
    wall = _wall(9)
    inside = wall.copy()
    inside[0] = 0.5 * wall[0]  # one box short of the wall layout
    ev = GoalEvidence(TH, fade_done=False)
    before = _step(ev, _snap(0.0, inside, colors))
    assert ev.complete_now[GOALS.index("to-wall")] == 0.0 and before["e_done_to-wall"] == 0.0
    arrive = PushEvent(0, "red", int(0.5 * NS_PER_S), int(1.5 * NS_PER_S), tuple(inside[0]), tuple(wall[0]))
    done = _step(ev, _snap(2.0, wall, colors, pushes=[arrive]))
    # The push that completed the layout started before the onset: the goal is not yet left.
    assert ev.complete_now[GOALS.index("to-wall")] == 1.0 and done["e_done_to-wall"] == 1.0
    assert done["e_started"] == 0.0 and done["e_gone_to-wall"] == 0.0
    moved = wall.copy()
    moved[4] = 0.7 * wall[4]
    push = ActivePush(4, "green", int(3.0 * NS_PER_S), tuple(wall[4]), tuple(moved[4]), (-0.2, 0.0))
    after = _step(ev, _snap(3.5, moved, colors, pushes=[arrive], active=[push]))
    assert ev.complete_now[GOALS.index("to-wall")] == 0.0 and after["e_done_to-wall"] == 1.0
    assert after["e_started"] == 1.0 and after["e_gone_to-wall"] == 1.0
    assert after["e_gone_to-line"] == 0.0 and after["e_gone_to-groups"] == 0.0
    assert after["e_since_any"] == 1.0 and after["e_since_count"] == 1.0 / 9
    assert after["e_since_wall"] == 0.0  # the one box pushed since left the wall


def test_a_completion_fades_as_boxes_are_pushed_after_it():
    # The wall layout finished, then boxes pushed inside one by one (a goal whose end the tests may
    # miss): "wall done, and left" weighs the share of boxes not pushed since; one box pushed twice
    # counts once; every box pushed since leaves nothing of it. Without the fade it stays whole.
    colors = ["red", "green", "blue"] * 3
    wall = _wall(9)
    faded, whole = GoalEvidence(TH, fade_done=True), GoalEvidence(TH, fade_done=False)
    for ev in (faded, whole):
        _step(ev, _snap(0.0, wall, colors))
    xy = wall.copy()
    pushes: list[PushEvent] = []
    t = 1.0
    for k in [0, 1, 1, *range(2, 9)]:
        start = tuple(xy[k])
        xy[k] = xy[k] * (0.6 if k not in [p.track_id for p in pushes] else 0.9)
        pushes.append(PushEvent(k, colors[k], int(t * NS_PER_S), int((t + 0.5) * NS_PER_S), start, tuple(xy[k])))
        t += 1.0
        out, plain = (_step(ev, _snap(t, xy, colors, pushes=pushes)) for ev in (faded, whole))
        pushed = len({p.track_id for p in pushes})
        assert out["e_since_count"] == pushed / 9 and out["e_started"] == 1.0
        assert out["e_done_to-wall"] == pytest.approx(1.0 - pushed / 9)
        assert out["e_gone_to-wall"] == pytest.approx(1.0 - pushed / 9)
        assert out["e_gone_to-line"] == 0.0 and out["e_gone_to-groups"] == 0.0
        assert plain["e_done_to-wall"] == 1.0 and plain["e_gone_to-wall"] == 1.0
        # Only those entries differ.
        changed = {name for name in EVIDENCE_NAMES if out[name] != plain[name]}
        assert changed <= {"e_done_to-wall", "e_gone_to-wall"}
    assert out["e_done_to-wall"] == 0.0 and out["e_gone_to-wall"] == 0.0


def test_boxes_pushed_since_onset_count_as_grouped_only_beside_their_own_colour():
    colors = ["red", "green", "blue"] * 3
    wall = _wall(9)
    ev = GoalEvidence(TH, fade_done=False)
    _step(ev, _snap(0.0, wall, colors))  # the wall layout finished: onset
    inward = -wall[3] / np.linalg.norm(wall[3])
    by_red = wall.copy()
    by_red[0] = wall[3] + 1.05 * SIDE_R * inward  # red box 0 put beside red box 3
    push = PushEvent(0, "red", int(0.5 * NS_PER_S), int(1.5 * NS_PER_S), tuple(wall[0]), tuple(by_red[0]))
    out = _step(ev, _snap(2.0, by_red, colors, pushes=[push]))
    assert out["e_gone_to-wall"] == 1.0 and out["e_since_grouped"] == 1.0
    by_green = wall.copy()
    by_green[0] = wall[4] + 1.05 * SIDE_R * inward  # ... or beside green box 4 instead
    push = PushEvent(0, "red", int(0.5 * NS_PER_S), int(1.5 * NS_PER_S), tuple(wall[0]), tuple(by_green[0]))
    ev = GoalEvidence(TH, fade_done=False)
    _step(ev, _snap(0.0, wall, colors))
    out = _step(ev, _snap(2.0, by_green, colors, pushes=[push]))
    assert out["e_gone_to-wall"] == 1.0 and out["e_since_grouped"] == 0.0
    # Back on the wall: a new onset of the same goal, nothing pushed since it.
    back = PushEvent(0, "red", int(2.5 * NS_PER_S), int(3.5 * NS_PER_S), tuple(by_green[0]), tuple(wall[0]))
    out = _step(ev, _snap(4.0, wall, colors, pushes=[push, back]))
    assert ev.complete_now[GOALS.index("to-wall")] == 1.0 and out["e_started"] == 0.0 and out["e_since_any"] == 0.0


def test_a_box_left_a_gap_from_its_own_colour_counts_as_grouped_with_the_loose_tier():
    colors = ["red", "green", "blue"] * 3
    wall = _wall(9)
    inward = -wall[3] / np.linalg.norm(wall[3])
    near_red = wall.copy()
    near_red[0] = wall[3] + 1.35 * SIDE_R * inward  # a gap of 0.35 side from red box 3; others 3.5x as far
    push = PushEvent(0, "red", int(0.5 * NS_PER_S), int(1.5 * NS_PER_S), tuple(wall[0]), tuple(near_red[0]))
    grouped = {}
    for name, th in (("tight", TH_SIDES), ("loose", TH_LOOSE)):
        ev = GoalEvidence(th, fade_done=False)
        _step(ev, _snap(0.0, wall, colors))
        grouped[name] = _step(ev, _snap(2.0, near_red, colors, pushes=[push]))["e_since_grouped"]
    assert grouped == {"tight": 0.0, "loose": 1.0}


def _layouts(rng: np.random.Generator):
    """Finished and nearly finished layouts (each goal, with one box nudged) and random scatters."""
    g_xy, g_cs = _groups()
    gapped = _groups(pitch_sides=1.5, radius=0.6)
    yield g_xy, g_cs
    yield gapped
    yield _line(7), [0, 1, 2, 0, 1, 2, 0]
    yield _wall(9), [k % 3 for k in range(9)]
    for xy, cs in ((g_xy, g_cs), gapped, (_line(7), [0, 1, 2, 0, 1, 2, 0]), (_wall(9), [k % 3 for k in range(9)])):
        for scale in (0.05, 0.15, 0.4):
            nudged = xy.copy()
            nudged[rng.integers(len(xy))] += rng.normal(0.0, scale, 2)
            yield nudged, cs
    for n in (1, 2, 3, 6, 12):
        r = np.sqrt(rng.uniform(0, 0.9, n))
        phi = rng.uniform(0, 2 * math.pi, n)
        yield np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1), rng.integers(0, 3, n).tolist()


@pytest.mark.parametrize("th", [TH, TH_LOOSE], ids=["tight", "loose"])
def test_complete_flags_agree_with_the_completion_fractions(th):
    rng = np.random.default_rng(5)
    seen = set()
    for xy, cs in _layouts(rng):
        xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
        expected = complete_goals(completion(xs, ys, cs, th))
        assert complete_flags(xs, ys, cs, th) == expected
        assert complete_flags(xs, ys, cs, th, _nearest_d2(xs, ys, cs)) == expected
        seen.add(tuple(expected))
    assert len(seen) >= 3  # complete and incomplete layouts were both exercised


def test_neighbours_follow_single_and_multiple_moves():
    rng = np.random.default_rng(11)
    xy, cs = _groups()
    nb = _Neighbours()
    for step in range(60):
        if step % 10 == 0:
            moving = rng.choice(len(xy), size=1 + step % 3, replace=False)
        if step % 7 != 3:  # every seventh step nothing moves
            xy[moving] += rng.normal(0.0, 0.04, (len(moving), 2))
        xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
        assert nb.update(xs, ys, cs) == _nearest_d2(xs, ys, cs)
    fewer = (xs[:-1], ys[:-1], cs[:-1])  # a box lost: rebuilt from scratch
    assert nb.update(*fewer) == _nearest_d2(*fewer)


def test_nearest_pairs_give_each_boxs_first_nearest_like_and_unlike_box():
    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 12):
        # Points on a coarse grid so that equal distances (ties) occur.
        xy = rng.integers(-3, 4, (n, 2)) * 0.1
        cs = rng.integers(0, 3, n).tolist()
        xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
        near, arg = _nearest_d2_arg(xs, ys, cs)
        for i in range(n):
            rows = {True: [], False: []}
            for j in range(n):
                if j != i:
                    rows[cs[j] == cs[i]].append(((xs[i] - xs[j]) ** 2 + (ys[i] - ys[j]) ** 2, j))
            for same, k in ((True, 0), (False, 1)):
                d2, j = min(rows[same], default=(math.inf, -1))  # min keeps the lowest index of a tie
                assert (near[i][k], arg[i][k]) == (d2, j)


def test_of_two_equally_large_clusters_the_one_with_the_lowest_box_counts():
    # Colour 0 in two pairs; the first pair has a box of colour 1 right beside it.
    xs = [0.0, 0.1, 0.6, 0.7, 0.05]
    ys = [0.0, 0.0, 0.0, 0.0, 0.05]
    cs = [0, 0, 0, 0, 1]
    th = dataclasses.replace(TH, eps_group_r=0.15)
    assert group_fraction(xs, ys, cs, th) == pytest.approx(1 / 5)  # the lone colour-1 box only
    order = [2, 3, 0, 1, 4]  # the same layout with the far pair first
    assert group_fraction([xs[i] for i in order], [ys[i] for i in order], cs, th) == pytest.approx(3 / 5)


def _along_wall(xy: np.ndarray, moves: dict[int, float]) -> np.ndarray:
    """`xy` with box i slid `moves[i]` box sides along the wall (same distance from the centre)."""
    out = xy.copy()
    for i, sides in moves.items():
        rho = float(np.hypot(*xy[i]))
        a = float(np.arctan2(xy[i, 1], xy[i, 0])) + sides * SIDE_R / rho
        out[i] = rho * np.array([np.cos(a), np.sin(a)])
    return out


def test_a_short_push_that_keeps_the_finished_layout_is_tidying_not_a_new_goal():
    colors = ["red", "green", "blue"] * 3
    wall = _wall(9)
    for sides, tidying in ((0.5, True), (3.0, False)):
        ev = GoalEvidence(TH, fade_done=False)
        _step(ev, _snap(0.0, wall, colors))  # the wall layout finished: onset
        moved = _along_wall(wall, {2: sides})
        push = PushEvent(2, "blue", int(1.0 * NS_PER_S), int(2.0 * NS_PER_S), tuple(wall[2]), tuple(moved[2]))
        out = _step(ev, _snap(3.0, moved, colors, pushes=[push]))
        assert ev.complete_now[GOALS.index("to-wall")] == 1.0  # still against the wall either way
        # Nudged half a side: the finished goal tidied, nothing pushed since. Three sides: a new goal's push.
        assert out["e_started"] == (0.0 if tidying else 1.0) and out["e_since_any"] == (0.0 if tidying else 1.0)
        assert out["e_gone_to-wall"] == (0.0 if tidying else 1.0) and out["e_done_to-wall"] == 1.0
        if tidying:  # the next push, far or not, is the next goal's
            away = moved.copy()
            away[5] = 0.5 * moved[5]
            push2 = PushEvent(5, "blue", int(4.0 * NS_PER_S), int(5.0 * NS_PER_S), tuple(moved[5]), tuple(away[5]))
            out = _step(ev, _snap(6.0, away, colors, pushes=[push, push2]))
            assert out["e_started"] == 1.0 and out["e_since_count"] == 1.0 / 9 and out["e_since_wall"] == 0.0


def test_a_tidying_push_after_a_push_of_the_next_goal_does_not_undo_it():
    colors = ["red", "green", "blue"] * 3
    wall = _wall(9)
    far = _along_wall(wall, {2: 3.0})  # box 2 three sides along the wall: a wall layout, the next goal's push
    both = _along_wall(far, {5: 0.5})  # then box 5 nudged half a side
    push_a = PushEvent(2, "blue", int(1.0 * NS_PER_S), int(2.0 * NS_PER_S), tuple(wall[2]), tuple(far[2]))
    nudge = PushEvent(5, "blue", int(4.0 * NS_PER_S), int(5.0 * NS_PER_S), tuple(wall[5]), tuple(both[5]))
    # The far push finished before the nudge, or still under way when the nudge ends.
    active_a = ActivePush(2, "blue", int(3.5 * NS_PER_S), tuple(wall[2]), tuple(far[2]), (0.1, 0.0))
    for finished, active in (([push_a, nudge], []), ([nudge], [active_a])):
        ev = GoalEvidence(TH, fade_done=False)
        _step(ev, _snap(0.0, wall, colors))  # the wall layout finished: onset
        out = _step(ev, _snap(6.0, both, colors, pushes=finished, active=active))
        assert ev.complete_now[GOALS.index("to-wall")] == 1.0
        assert out["e_started"] == 1.0 and out["e_since_count"] == 2.0 / 9 and out["e_gone_to-wall"] == 1.0


def test_nudges_in_quick_succession_are_tidying_once_all_have_ended():
    # A push is reported only after its rest time, so the next nudge may be under way by then.
    colors = ["red", "green", "blue"] * 3
    wall = _wall(9)
    moved = _along_wall(wall, {2: 0.5, 5: 0.5})
    first = PushEvent(2, "blue", int(1.0 * NS_PER_S), int(2.0 * NS_PER_S), tuple(wall[2]), tuple(moved[2]))
    second_on = ActivePush(5, "blue", int(3.0 * NS_PER_S), tuple(wall[5]), tuple(moved[5]), (0.05, 0.0))
    second = PushEvent(5, "blue", int(3.0 * NS_PER_S), int(4.0 * NS_PER_S), tuple(wall[5]), tuple(moved[5]))
    ev = GoalEvidence(TH, fade_done=False)
    _step(ev, _snap(0.0, wall, colors))  # the wall layout finished: onset
    during = _step(ev, _snap(3.5, moved, colors, pushes=[first], active=[second_on]))
    assert during["e_started"] == 1.0  # undecided while the second nudge is under way
    after = _step(ev, _snap(6.0, moved, colors, pushes=[first, second]))
    assert after["e_started"] == 0.0 and after["e_since_any"] == 0.0 and after["e_done_to-wall"] == 1.0
