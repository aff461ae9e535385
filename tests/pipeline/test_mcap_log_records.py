"""MCAP log: per-frame JSON records written by format strings, and the Foxglove views' drawing rate."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import ConfigError
from pipeline.mcap_format import (
    TOPIC_ANNOTATIONS,
    TOPIC_DETECTIONS,
    TOPIC_TRACKS,
    TOPIC_WORLD,
)
from pipeline.mcap_log import McapLogger
from pipeline.mcap_read import read_log
from pipeline.records import ArenaCalibration, Detection, PartialView, Track

ARENA = ArenaCalibration(cx_px=320.0, cy_px=240.0, r_px=200.0, radius_m=1.5)
_JSON = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False)

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
colors = st.sampled_from(["red", "green", "blue", "rød", 'a"b', "infra", "x\\y"])


def _reference_tracks(frame, tracks) -> bytes:
    items = [
        {"track_id": int(t.track_id), "color": t.color, "xy_m": [float(v) for v in t.xy_m],
         "v_mps": [float(v) for v in t.v_mps], "visible": bool(t.visible), "pos_std_m": float(t.pos_std_m)}
        for t in tracks
    ]
    return _JSON.encode({"frame": frame, "tracks": items}).encode()


def _reference_detections(frame, dets) -> bytes:
    items = [
        {"color": d.color, "xy_px": [float(v) for v in d.xy_px], "xy_m": [float(v) for v in d.xy_m],
         "area_px": float(d.area_px)}
        | ({} if d.partial is None else {"partial": {
            "hull_m": [[float(x), float(y)] for x, y in d.partial.hull_m],
            "max_extent_m": float(d.partial.max_extent_m)}})
        for d in dets
    ]
    return _JSON.encode({"frame": frame, "detections": items}).encode()


def _written(path, topic) -> list[bytes]:
    return [m.data for m in read_log(path, topics=[topic])]


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 10**6), colors, st.lists(floats, min_size=5, max_size=5), st.booleans(),
                       st.none() | st.lists(st.tuples(floats, floats), min_size=1, max_size=5)),
             max_size=6),
    st.booleans(),
)
def test_track_and_detection_messages_are_the_json_encoders_bytes(tmp_path_factory, rows, numpy_types):
    """Whatever the numbers (tiny, huge, -0.0, NaN, infinities) and colour names, the per-frame
    messages hold exactly the bytes the JSON encoder writes for the same records, partial views'
    hulls included, and read back as the records written."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    wrap = np.float64 if numpy_types else float
    tracks = [
        Track(4, 10, np.int64(i) if numpy_types else i, c, (wrap(v[0]), wrap(v[1])), (wrap(v[2]), v[3]),
              np.bool_(vis) if numpy_types else vis, wrap(v[4]))
        for i, c, v, vis, _ in rows
    ]
    dets = [
        Detection(4, 10, c, (v[0], wrap(v[1])), (wrap(v[2]), v[3]), wrap(v[4]),
                  None if hull is None else PartialView(tuple((wrap(x), y) for x, y in hull), wrap(v[0])))
        for _, c, v, _, hull in rows
    ]
    with McapLogger(path, views=False) as log:
        log.log_detections(10, 4, dets)
        log.log_tracks(10, 4, tracks)
    assert _written(path, TOPIC_TRACKS) == [_reference_tracks(4, tracks)]
    assert _written(path, TOPIC_DETECTIONS) == [_reference_detections(4, dets)]
    (back,) = [m.value for m in read_log(path, topics=[TOPIC_DETECTIONS])]
    assert [d.partial is None for d in back] == [d.partial is None for d in dets]
    for got, want in zip(back, dets, strict=True):
        if want.partial is not None:
            assert _same_floats(got.partial.hull_m, want.partial.hull_m)
            assert _same_floats([got.partial.max_extent_m], [want.partial.max_extent_m])


def _same_floats(a, b) -> bool:
    """Equal numbers, NaN equal to NaN."""
    fa, fb = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    return fa.shape == fb.shape and bool(np.all((fa == fb) | (np.isnan(fa) & np.isnan(fb))))


def test_a_non_integer_track_id_is_written_as_it_is(tmp_path):
    path = tmp_path / "run.mcap"
    tracks = [Track(0, 0, 2.5, "red", (0.1, 0.2), (0.0, 0.0), True, 0.01)]  # type: ignore[arg-type]
    with McapLogger(path, views=False) as log:
        log.log_tracks(0, 0, tracks)
    assert json.loads(_written(path, TOPIC_TRACKS)[0])["tracks"][0]["track_id"] == 2.5


@pytest.mark.parametrize("every", [1, 3, 8])
def test_views_are_drawn_every_n_frames_while_records_are_logged_every_frame(tmp_path, every):
    path = tmp_path / "run.mcap"
    n = 20
    with McapLogger(path, views_every_frames=every, arena=ARENA) as log:
        for f in range(n):
            t = f * 66_666_667
            log.log_detections(t, f, [Detection(f, t, "red", (300.0 + f, 200.0), (0.1, 0.3), 144.0)])
            log.log_tracks(t, f, [Track(f, t, 0, "red", (0.1, 0.3), (0.0, 0.0), True, 0.01)])
    drawn = [f for f in range(n) if f % every == 0]
    assert [m.frame for m in read_log(path, topics=[TOPIC_TRACKS])] == list(range(n))
    assert [m.frame for m in read_log(path, topics=[TOPIC_DETECTIONS])] == list(range(n))
    assert [m.frame for m in read_log(path, topics=[TOPIC_ANNOTATIONS])] == drawn
    # the arena outline at t = 0, then one scene per drawn frame
    assert [m.frame for m in read_log(path, topics=[TOPIC_WORLD])][1:] == drawn


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_views_every_frames_is_validated(tmp_path, bad):
    with pytest.raises(ConfigError, match="views_every_frames"):
        McapLogger(tmp_path / "run.mcap", views_every_frames=bad)


def test_images_get_chunks_of_their_own(tmp_path):
    """A reader of the record channels never has to decompress a JPEG: no chunk mixes an image
    with other messages, and every record still reads back in order."""
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    with McapLogger(path, arena=ARENA, max_chunk_frames=3) as log:
        for f in range(12):
            t = f * 66_666_667
            if f % 4 == 0:
                log.log_image(t, bytes(range(256)) * 40, f)
            log.log_detections(t, f, [Detection(f, t, "red", (300.0, 200.0), (0.1, 0.3), 144.0)])
            log.log_tracks(t, f, [Track(f, t, 0, "red", (0.1, 0.3), (0.0, 0.0), True, 0.01)])
            log.log_active(t, [])
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    image_cid = next(c.id for c in summary.channels.values() if c.topic == "/camera/image")
    with_images = [ci for ci in summary.chunk_indexes if image_cid in ci.message_index_offsets]
    assert len(with_images) == 3
    assert all(list(ci.message_index_offsets) == [image_cid] for ci in with_images)
    assert [m.frame for m in read_log(path, topics=[TOPIC_TRACKS])] == list(range(12))
    assert [m.frame for m in read_log(path, topics=["/camera/image"])] == [0, 4, 8]
