import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from models.features import FeatureExtractor, FeatureParams
from models.strokes import StrokeJoiner, continue_move, join_strokes
from pipeline.records import NS_PER_S, ActivePush, PushEvent, SceneSnapshot


def stroke(track_id, t0, t1, start, end, color="red"):
    return PushEvent(track_id, color, int(t0 * NS_PER_S), int(t1 * NS_PER_S), tuple(start), tuple(end))


def snapshot(xy, colors, pushes=(), active=(), t_s=0.0, ids=None):
    xy = np.asarray(xy, dtype=float)
    return SceneSnapshot(
        t_ns=int(round(t_s * NS_PER_S)),
        track_ids=tuple(range(len(xy))) if ids is None else tuple(ids),
        colors=tuple(colors),
        xy_m=xy,
        v_mps=np.zeros_like(xy),
        pushes=tuple(pushes),
        active=tuple(active),
        arena_radius_m=1.5,
    )


def test_a_box_pushed_in_strokes_is_one_move():
    a1 = stroke(7, 0, 2, (0.0, 0.0), (0.3, 0.0))
    a2 = stroke(7, 5, 6, (0.3, 0.0), (0.5, 0.1))
    b = stroke(8, 8, 9, (1.0, 0.0), (1.0, 0.4), color="blue")
    a3 = stroke(7, 11, 12, (0.5, 0.1), (0.6, 0.1))
    moves = join_strokes([a1, a2, b, a3])
    assert moves == (stroke(7, 0, 6, (0.0, 0.0), (0.5, 0.1)), b, a3)  # another box between: two moves
    assert join_strokes([b]) == (b,) and join_strokes([]) == ()


def test_a_new_stroke_of_the_last_box_continues_its_move():
    a1 = stroke(7, 0, 2, (0.0, 0.0), (0.3, 0.0))
    b = stroke(8, 3, 4, (1.0, 0.0), (1.0, 0.4), color="blue")
    moving_a = ActivePush(7, "red", int(5 * NS_PER_S), (0.3, 0.0), (0.4, 0.0), (0.2, 0.0))
    moves, active = continue_move((b, a1), [moving_a])
    assert moves == (b,)
    assert active == (ActivePush(7, "red", 0, (0.0, 0.0), (0.4, 0.0), (0.2, 0.0)),)
    # A push of any other box, or after another box's push, starts a move of its own.
    assert continue_move((a1, b), [moving_a]) == ((a1, b), (moving_a,))
    assert continue_move((), [moving_a]) == ((), (moving_a,))


push_lists = st.lists(
    st.tuples(st.integers(0, 3), st.floats(-1, 1), st.floats(-1, 1)), max_size=12
).map(lambda rows: [stroke(tid, k, k + 0.5, (0.0, 0.0), (x, y)) for k, (tid, x, y) in enumerate(rows)])


@settings(max_examples=60, deadline=None)
@given(st.lists(push_lists, min_size=1, max_size=4), st.integers(0, 3))
def test_the_joiner_agrees_with_joining_afresh(histories, active_box):
    # Each history grows stroke by stroke (as a run does); a new history replaces the last (a reset).
    joiner = StrokeJoiner()
    for pushes in histories:
        for n in range(len(pushes) + 1):
            moving = ActivePush(active_box, "red", 10**12, (0.0, 0.0), (0.1, 0.1), (0.1, 0.0))
            out = joiner.step(snapshot([[0.0, 0.0]], ["red"], pushes[:n], [moving], ids=[active_box]))
            assert (out.pushes, out.active) == continue_move(join_strokes(pushes[:n]), [moving])


def test_features_see_the_move_not_its_strokes():
    # Five boxes; the red box 0 reaches the line through the others in three strokes. Once it rests,
    # the I and G blocks read as for one push from where it started to where it ended.
    xy = [[0.6, 0.0], [0.0, -0.3], [0.3, -0.3], [0.9, -0.3], [-0.3, -0.3]]
    colors = ["red", "green", "blue", "green", "blue"]
    strokes = [
        stroke(0, 10, 11, (0.6, 0.6), (1.1, 0.5)),  # a winding path: the strokes' ends are no line
        stroke(0, 15, 16, (1.1, 0.5), (0.3, 0.2)),
        stroke(0, 20, 21, (0.3, 0.2), (0.6, -0.3)),
    ]
    earlier = [stroke(k, k, k + 0.5, (0.0, 0.5), tuple(xy[k]), color=colors[k]) for k in (1, 2, 3, 4)]
    xy[0] = [0.6, -0.3]
    one_push = stroke(0, 10, 21, (0.6, 0.6), (0.6, -0.3))
    params = FeatureParams(feature_set="S+D+I+P+E+G")
    names = FeatureExtractor(params).names
    joined = FeatureExtractor(params).step(snapshot(xy, colors, [*earlier, *strokes], t_s=30)).values
    single = FeatureExtractor(params).step(snapshot(xy, colors, [*earlier, one_push], t_s=30)).values
    studied = FeatureExtractor(FeatureParams(feature_set=params.feature_set, join_strokes=False))
    apart = studied.step(snapshot(xy, colors, [*earlier, *strokes], t_s=30)).values
    read_moves = [k for k, n in enumerate(names) if n.startswith(("f5", "f6", "f7", "gain_", "g_"))]
    np.testing.assert_array_equal(joined[read_moves], single[read_moves])
    assert not np.array_equal(apart[read_moves], single[read_moves])  # strokes as pushes read otherwise
    # The last three pushed boxes lie on a line only when the strokes are one push.
    f7 = names.index("f7_line_last3")
    assert joined[f7] == 1.0 and apart[f7] == 0.0
