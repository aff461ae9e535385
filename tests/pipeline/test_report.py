"""The lines `process` prints for people: what it measured of the scene, the boxes it followed."""

from __future__ import annotations

import numpy as np

from pipeline.records import ArenaCalibration, IntentEstimate, s_to_ns
from pipeline.report import NO_BOXES_LABEL, format_box_counts, format_scene, format_segments, label_segments


def test_the_scene_line_gives_the_circle_its_scale_and_where_it_came_from():
    arena = ArenaCalibration(cx_px=321.4, cy_px=238.6, r_px=200.0, radius_m=1.5)
    found = format_scene(arena, given=False, box_side_m=0.225)
    assert found == (
        "arena: floor edge centred at (321, 239) px, radius 200 px = 1.5 m (7.5 mm a pixel; found in the first "
        "frames); box side 0.225 m (30 px)"
    )
    given = format_scene(arena, given=True, box_side_m=None)
    assert "given by --arena-px" in given and given.endswith("; box side not measured")


def test_box_counts_line():
    line = format_box_counts({"red": 3, "green": 2, "blue": 4}, 1)
    assert line == "boxes: 9 tracked (3 red, 2 green, 4 blue); 1 push"
    assert format_box_counts({}, 0) == "boxes: none tracked; 0 pushes"


def test_a_tinted_floor_adds_the_balance_line_and_a_white_lit_one_does_not():
    arena = ArenaCalibration(cx_px=320.0, cy_px=240.0, r_px=200.0, radius_m=1.5)
    tinted = format_scene(arena, given=False, box_side_m=0.2, balance_gains=(1.21, 0.79, 1.1))
    assert tinted.splitlines()[1] == (
        "light: the floor is tinted; colours balanced with gains B 1.21, G 0.79, R 1.10 (detection.white_balance)"
    )
    assert "\n" not in format_scene(arena, given=False, box_side_m=0.2, balance_gains=None)
    limited = format_scene(arena, given=False, box_side_m=0.2, balance_gains=(1.5, 0.79, 1.1), max_balance_gain=1.5)
    assert limited.splitlines()[1] == (
        "light: the floor is tinted; colours partly balanced with gains B 1.50, G 0.79, R 1.10 "
        "(detection.white_balance, limited by detection.max_balance_gain)"
    )


def _estimates(labels: str, period_s: float = 0.5) -> list[IntentEstimate]:
    names = {"L": "to-line", "W": "to-wall", "G": "to-groups"}
    p = {"L": (0.8, 0.1, 0.1), "W": (0.1, 0.8, 0.1), "G": (0.1, 0.1, 0.8)}
    return [IntentEstimate(s_to_ns(k * period_s), names[c], p[c]) for k, c in enumerate(labels)]


def test_label_segments_end_where_the_next_starts_and_the_last_where_the_stream_ended():
    segments = label_segments(_estimates("LLWWWG"), end_ns=s_to_ns(2.9))
    assert [(s.label, s.t_start_s, s.t_end_s) for s in segments] == [
        ("to-line", 0.0, 1.0), ("to-wall", 1.0, 2.5), ("to-groups", 2.5, 2.9)
    ]
    assert segments[0].mean_confidence == 0.8
    # Without the stream's end (or one before the last row) the last segment ends at the last row.
    assert label_segments(_estimates("LW"))[-1].t_end_s == 0.5
    assert label_segments(_estimates("LW"), end_ns=s_to_ns(0.2))[-1].t_end_s == 0.5


def test_observations_with_no_box_in_view_are_a_segment_of_their_own():
    lead = [IntentEstimate(s_to_ns(0.5 * k), "to-groups", (0.26, 0.3, 0.44), observed=False) for k in range(4)]
    rest = [IntentEstimate(e.t_ns + s_to_ns(2.0), e.label, e.p) for e in _estimates("GGLL")]
    segments = label_segments(lead + rest, end_ns=s_to_ns(4.0))
    # The model's bet before any box was seen is not a reading of the scene: to-groups begins at 2.0 s.
    assert [(s.label, s.t_start_s, s.t_end_s) for s in segments] == [
        (NO_BOXES_LABEL, 0.0, 2.0), ("to-groups", 2.0, 3.0), ("to-line", 3.0, 4.0)
    ]
    assert np.isnan(segments[0].mean_confidence) and segments[1].mean_confidence == 0.8
    table = format_segments(segments).splitlines()
    assert table[1].split() == ["0.0", "2.0", "no", "boxes", "-"]
    assert table[2].split() == ["2.0", "3.0", "to-groups", "0.80"]
