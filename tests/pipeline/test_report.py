"""The lines `process` prints for people: what it measured of the scene, the boxes it followed."""

from __future__ import annotations

from pipeline.records import ArenaCalibration
from pipeline.report import format_box_counts, format_scene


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
