"""MCAP log: round trip of every record, readability by mcap's own reader, truncation and repair."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader

from pipeline.errors import ConfigError, InputError
from pipeline.mcap_format import (
    LOG_FORMAT_VERSION,
    TOPIC_ACTIVE,
    TOPIC_ANNOTATIONS,
    TOPIC_ARENA,
    TOPIC_CONFIG,
    TOPIC_DETECTIONS,
    TOPIC_FEATURES,
    TOPIC_IMAGE,
    TOPIC_INTENT,
    TOPIC_LOG,
    TOPIC_PUSHES,
    TOPIC_TRACKS,
    TOPIC_WORLD,
)
from pipeline.mcap_log import McapLogger
from pipeline.mcap_read import (
    TruncatedLogWarning,
    log_info,
    read_log,
    repair_log,
)
from pipeline.records import (
    COLORS,
    ActivePush,
    ArenaCalibration,
    Detection,
    IntentEstimate,
    Observation,
    PushEvent,
    Track,
    s_to_ns,
)
from tests.log_rewrite import rewrite_log

FPS = 15.0
ARENA = ArenaCalibration(cx_px=330.5, cy_px=236.0, r_px=201.25, radius_m=1.5)
FEATURE_NAMES = ("d_line", "d_wall", "d_group", "speed")


def _frame_records(f: int, rng: np.random.Generator) -> tuple[int, list[Detection], list[Track]]:
    t = s_to_ns(f / FPS)
    n = 1 + f % 5
    dets, tracks = [], []
    for i in range(n):
        xy_px = (float(rng.uniform(0, 640)), float(rng.uniform(0, 480)))
        xy_m = tuple(float(v) for v in ARENA.px_to_world(np.array(xy_px))[0])
        color = COLORS[i % 3]
        dets.append(Detection(f, t, color, xy_px, xy_m, float(rng.uniform(50, 900))))
        tracks.append(
            Track(f, t, 10 + i, color, xy_m, (float(rng.normal()), float(rng.normal())), bool(i % 2),
                  float(rng.uniform(0.001, 0.1)))
        )
    return t, dets, tracks


def _jpeg(f: int) -> bytes:
    # Not a decodable JPEG; the log stores the bytes opaquely, which is what the round trip checks.
    return b"\xff\xd8\xff\xe0" + bytes([f % 256]) * (200 + 37 * f) + b"\xff\xd9"


def write_scene(path: Path, n_frames: int = 60, **kwargs) -> dict[str, list]:
    """Write a hand-built run; returns what was logged, by topic, for comparison."""
    rng = np.random.default_rng(7)
    expect: dict[str, list] = {k: [] for k in (TOPIC_IMAGE, TOPIC_DETECTIONS, TOPIC_TRACKS, TOPIC_PUSHES,
                                               TOPIC_ACTIVE, TOPIC_FEATURES, TOPIC_INTENT)}
    with McapLogger(path, **kwargs) as log:
        log.log_config({"detector": {"min_area_px": 40.0}, "fps": FPS}, model={"name": "crf", "sha": "abc"})
        log.log_arena(0, ARENA)
        for f in range(n_frames):
            t, dets, tracks = _frame_records(f, rng)
            log.log_image(t, _jpeg(f), f)
            log.log_detections(t, f, dets)
            log.log_tracks(t, f, tracks)
            active = [ActivePush(11, "green", t - 10**8, (0.0, 0.1), tracks[0].xy_m, (0.2, -0.1))] if f % 3 else []
            log.log_active(t, active)
            expect[TOPIC_IMAGE].append((t, f, _jpeg(f)))
            expect[TOPIC_DETECTIONS].append((t, f, dets))
            expect[TOPIC_TRACKS].append((t, f, tracks))
            expect[TOPIC_ACTIVE].append((t, None, active))
            if f % 10 == 9:
                push = PushEvent(12, "blue", t - 2 * 10**9, t, (0.5, -0.25), (1.0, 0.125))
                log.log_pushes(t, [push])
                # The box count is logged when known; older logs have none (read back as None).
                obs = Observation(t, rng.normal(size=len(FEATURE_NAMES)), (None, 0, 12)[(f // 10) % 3])
                log.log_features(t, obs, FEATURE_NAMES)
                p = rng.dirichlet(np.ones(3))
                # A belief made with no box in view is marked so; the flag is read back (default True).
                est = IntentEstimate(
                    t, ("to-line", "to-wall", "to-groups")[int(np.argmax(p))], tuple(map(float, p)), obs.n_boxes != 0
                )
                log.log_intent(t, est)
                expect[TOPIC_PUSHES].append((t, None, [push]))
                expect[TOPIC_FEATURES].append((t, None, obs))
                expect[TOPIC_INTENT].append((t, None, est))
    return expect


@pytest.fixture()
def scene(tmp_path: Path) -> tuple[Path, dict[str, list]]:
    path = tmp_path / "run.mcap"
    return path, write_scene(path)


def test_round_trip_every_record_type(scene) -> None:
    path, expect = scene
    got: dict[str, list] = {}
    for m in read_log(path):
        got.setdefault(m.topic, []).append(m)
    for topic in (TOPIC_IMAGE, TOPIC_DETECTIONS, TOPIC_TRACKS, TOPIC_PUSHES, TOPIC_ACTIVE, TOPIC_INTENT):
        assert [(m.t_ns, m.frame, m.value) for m in got[topic]] == expect[topic], topic
    feats = got[TOPIC_FEATURES]
    assert len(feats) == len(expect[TOPIC_FEATURES])
    for m, (t, _, obs) in zip(feats, expect[TOPIC_FEATURES], strict=True):
        assert m.t_ns == t == m.value.observation.t_ns
        np.testing.assert_array_equal(m.value.observation.values, obs.values)
        assert m.value.observation.n_boxes == obs.n_boxes
        assert m.value.names == FEATURE_NAMES
    (arena,) = got[TOPIC_ARENA]
    assert arena.value == ARENA
    (config,) = got[TOPIC_CONFIG]
    assert config.value["log_format_version"] == LOG_FORMAT_VERSION
    assert config.value["config"] == {"detector": {"min_area_px": 40.0}, "fps": FPS}
    assert config.value["model"] == {"name": "crf", "sha": "abc"}
    assert isinstance(config.value["tool_version"], str)


def test_numpy_values_are_written_as_plain_json(tmp_path: Path) -> None:
    path = tmp_path / "np.mcap"
    det = Detection(np.int64(3), 5, "red", (np.float32(1.5), np.float64(2.0)), (0.25, 0.5), np.float32(10.0))
    with McapLogger(path) as log:
        log.log_config({"arr": np.arange(3), "p": Path("a/b")})
        log.log_detections(5, 3, [det])
    msgs = {m.topic: m for m in read_log(path)}
    assert msgs[TOPIC_CONFIG].value["config"] == {"arr": [0, 1, 2], "p": "a/b"}
    assert msgs[TOPIC_DETECTIONS].value == [Detection(3, 5, "red", (1.5, 2.0), (0.25, 0.5), 10.0)]


def test_topic_and_time_filters(scene) -> None:
    path, expect = scene
    lo, hi = expect[TOPIC_TRACKS][10][0], expect[TOPIC_TRACKS][20][0]
    msgs = list(read_log(path, topics=[TOPIC_TRACKS], start_ns=lo, end_ns=hi))
    assert [m.frame for m in msgs] == list(range(10, 20))
    assert all(m.topic == TOPIC_TRACKS for m in msgs)


def test_message_times_are_video_times_and_one_message_per_frame(scene) -> None:
    path, expect = scene
    with open(path, "rb") as f:
        reader = make_reader(f)
        rows = [(c.topic, m.log_time, m.publish_time) for _, c, m in reader.iter_messages(topics=[TOPIC_DETECTIONS])]
    assert [r[1] for r in rows] == [t for t, _, _ in expect[TOPIC_DETECTIONS]]
    assert all(r[1] == r[2] for r in rows)


def test_readable_by_mcap_reader_with_right_schema_encodings(scene) -> None:
    path, _ = scene
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        by_topic = {c.topic: c for c in summary.channels.values()}
        for topic, name in ((TOPIC_IMAGE, "foxglove.CompressedImage"), (TOPIC_ANNOTATIONS, "foxglove.ImageAnnotations"),
                            (TOPIC_WORLD, "foxglove.SceneUpdate"), (TOPIC_LOG, "foxglove.Log")):
            ch = by_topic[topic]
            schema = summary.schemas[ch.schema_id]
            assert (ch.message_encoding, schema.encoding, schema.name) == ("protobuf", "protobuf", name)
            fds = FileDescriptorSet.FromString(schema.data)
            messages = {f"{fd.package}.{m.name}" for fd in fds.file for m in fd.message_type}
            assert name in messages
            # every import of every file is itself in the set (a self-contained descriptor set)
            names = {fd.name for fd in fds.file}
            assert all(dep in names for fd in fds.file for dep in fd.dependency)
        for topic in (TOPIC_CONFIG, TOPIC_ARENA, TOPIC_DETECTIONS, TOPIC_TRACKS, TOPIC_PUSHES, TOPIC_ACTIVE,
                      TOPIC_FEATURES, TOPIC_INTENT):
            ch = by_topic[topic]
            schema = summary.schemas[ch.schema_id]
            assert (ch.message_encoding, schema.encoding) == ("json", "jsonschema")
            assert schema.name.startswith("boxintent.")
            assert json.loads(schema.data)["type"] == "object"
        n = sum(1 for _ in reader.iter_messages())
        assert n == summary.statistics.message_count > 0
        assert summary.statistics.chunk_count > 1


def test_protobuf_channels_decode_with_foxglove_classes(scene) -> None:
    path, expect = scene
    with open(path, "rb") as f:
        raw = {}
        for _, c, m in make_reader(f).iter_messages():
            raw.setdefault(c.topic, []).append(m.data)
    images = [CompressedImage.FromString(d) for d in raw[TOPIC_IMAGE]]
    assert [i.data for i in images] == [b for _, _, b in expect[TOPIC_IMAGE]]
    assert all(i.format == "jpeg" for i in images)
    assert images[3].timestamp.ToNanoseconds() == expect[TOPIC_IMAGE][3][0]
    anns = [ImageAnnotations.FromString(d) for d in raw[TOPIC_ANNOTATIONS]]
    assert len(anns) == len(expect[TOPIC_DETECTIONS])  # one combined message per frame
    for ann, (_, _, dets), (_, _, tracks) in zip(anns, expect[TOPIC_DETECTIONS], expect[TOPIC_TRACKS], strict=True):
        centres = [p.points[0] for p in ann.points if len(p.points) == 1]
        np.testing.assert_allclose([(c.x, c.y) for c in centres], [d.xy_px for d in dets])
        assert [t.text for t in ann.texts] == [str(t.track_id) for t in tracks]
    worlds = [SceneUpdate.FromString(d) for d in raw[TOPIC_WORLD]]
    assert worlds[0].entities[0].id == "arena"
    last_tracks = expect[TOPIC_TRACKS][-1][2]
    cubes = {e.id: e.cubes[0].pose.position for e in worlds[-1].entities}
    assert sorted(cubes) == sorted(f"track/{t.track_id}" for t in last_tracks)
    for t in last_tracks:
        pos = cubes[f"track/{t.track_id}"]
        assert (pos.x, pos.y) == pytest.approx(t.xy_m)
    logs = [Log.FromString(d) for d in raw[TOPIC_LOG]]
    assert len(logs) == len(expect[TOPIC_PUSHES]) and "track 12 (blue)" in logs[0].message


def test_log_info(scene) -> None:
    path, expect = scene
    info = log_info(path)
    assert info["truncated"] is False
    assert info["channels"][TOPIC_TRACKS]["count"] == len(expect[TOPIC_TRACKS])
    assert info["channels"][TOPIC_IMAGE]["schema"] == "foxglove.CompressedImage"
    assert info["end_ns"] == expect[TOPIC_TRACKS][-1][0]
    assert info["duration_s"] == pytest.approx(expect[TOPIC_TRACKS][-1][0] / 1e9)
    assert info["config"]["config"]["fps"] == FPS


def _cut(src: Path, dst: Path, n_bytes: int) -> None:
    dst.write_bytes(src.read_bytes()[:n_bytes])


def test_repair_leaves_out_messages_damaged_inside_and_says_how_many(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    expect = write_scene(full, n_frames=30)
    damage = {4: b"not json", 9: b'{"frame": 9, "detections": [{"color": "red"}]}', 12: b"\xff\xfe{"}
    damaged = rewrite_log(full, tmp_path / "damaged.mcap", replace={TOPIC_DETECTIONS: damage})
    with pytest.raises(InputError, match="corrupted log after"):
        list(read_log(damaged, topics=[TOPIC_DETECTIONS]))
    fixed = tmp_path / "fixed.mcap"
    with pytest.warns(UserWarning, match=r"left out 3 messages damaged beyond decoding \(3 /detections\)"):
        n = repair_log(damaged, fixed)
    with open(full, "rb") as f:
        assert n == make_reader(f).get_summary().statistics.message_count - 3
    frames = [m.frame for m in read_log(fixed, topics=[TOPIC_DETECTIONS])]
    assert frames == [f for _, f, _ in expect[TOPIC_DETECTIONS] if f not in damage]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an intact log is repaired without a word
        repair_log(full, tmp_path / "intact.mcap")


def test_a_killed_runs_log_damaged_inside_is_a_one_line_error_too(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    write_scene(full, n_frames=30)
    damage = {TOPIC_DETECTIONS: {4: b"\xff\xfe{"}}
    damaged = rewrite_log(full, tmp_path / "damaged.mcap", replace=damage, chunk_size=2048)
    cut = tmp_path / "cut.mcap"
    _cut(damaged, cut, int(0.8 * damaged.stat().st_size))
    assert log_info(cut)["truncated"] is True
    with pytest.raises(InputError, match="corrupted log after 4 messages .*mcap-repair"):
        list(read_log(cut, topics=[TOPIC_DETECTIONS]))
    fixed = tmp_path / "fixed.mcap"
    with pytest.warns(UserWarning, match=r"left out 1 message damaged beyond decoding"):
        repair_log(cut, fixed)
    assert 4 not in [m.frame for m in read_log(fixed, topics=[TOPIC_DETECTIONS])]


def _first_chunk_fields(data: bytes) -> dict[str, int]:
    """Offsets of the first chunk record's length fields (MCAP spec: opcode u8, record length u64,
    then start and end time u64, uncompressed size u64, crc u32, compression string, records u64)."""
    o = 8  # magic
    while data[o] != 0x06:
        (length,) = struct.unpack_from("<Q", data, o + 1)
        o += 9 + length
    (name_len,) = struct.unpack_from("<I", data, o + 9 + 28)
    return {"record": o + 1, "uncompressed": o + 9 + 16, "records": o + 9 + 28 + 4 + name_len}


@pytest.mark.parametrize("field", ["record", "uncompressed", "records"])
@pytest.mark.parametrize("footer", [True, False], ids=["indexed", "no-footer"])
def test_a_damaged_length_field_reads_as_a_damaged_log_not_a_memory_error(
    tmp_path: Path, field: str, footer: bool
) -> None:
    # A length read from the file is what the readers allocate: one flipped high byte asks for
    # exabytes. The log reads as far as it can, with a warning, or is refused with a one-line error.
    # Without its footer the log is read in file order (the chunks' own lengths), else by its index.
    # A reader that does not use the damaged field (the index gives chunk lengths) reads it all.
    full = tmp_path / "full.mcap"
    write_scene(full, n_frames=30)
    intact = len(list(read_log(full)))
    data = bytearray(full.read_bytes())
    struct.pack_into("<Q", data, _first_chunk_fields(bytes(data))[field], 2**62 + 12345)
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data) if footer else bytes(data[:-40]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            n = len(list(read_log(path)))
        except InputError as exc:
            assert "\n" not in str(exc)
        else:
            assert n == intact or any(issubclass(w.category, TruncatedLogWarning) for w in caught)
    try:
        info = log_info(path)
    except InputError as exc:
        assert "\n" not in str(exc)
    else:
        assert info["message_count"] == intact or info["truncated"]


def test_truncated_file_reads_prefix_and_repairs(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    expect = write_scene(full, n_frames=80, chunk_size=4096)
    frames_all = [f for _, f, _ in expect[TOPIC_TRACKS]]
    size = full.stat().st_size
    for frac in (0.2, 0.5, 0.77, 0.97):
        cut = tmp_path / f"cut{frac}.mcap"
        _cut(full, cut, int(size * frac))
        with pytest.raises(Exception):  # noqa: B017 (mcap's own indexed reader refuses it)
            with open(cut, "rb") as f:
                list(make_reader(f).iter_messages())
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            msgs = list(read_log(cut, topics=[TOPIC_TRACKS]))
        assert any(issubclass(w.category, TruncatedLogWarning) for w in caught)
        frames = [m.frame for m in msgs]
        assert frames == frames_all[: len(frames)]  # a prefix, in order
        assert [m.value for m in msgs] == [tr for _, _, tr in expect[TOPIC_TRACKS][: len(frames)]]
        assert log_info(cut)["truncated"] is True
        fixed = tmp_path / f"fixed{frac}.mcap"
        n = repair_log(cut, fixed)
        with open(fixed, "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary().statistics.message_count == n
            assert sum(1 for _ in reader.iter_messages()) == n
        assert [m.frame for m in read_log(fixed, topics=[TOPIC_TRACKS])] == frames
        assert log_info(fixed)["truncated"] is False
    # later cuts keep at least as much
    counts = [log_info(tmp_path / f"fixed{frac}.mcap")["message_count"] for frac in (0.2, 0.5, 0.77, 0.97)]
    assert counts == sorted(counts) and counts[-1] > 0


def test_a_damaged_summary_is_named_as_such_and_the_data_still_read(tmp_path: Path) -> None:
    # The footer is there (the writer finished): "truncated (no footer)" would send the user after a killed run.
    full = tmp_path / "full.mcap"
    expect = write_scene(full, n_frames=40, chunk_size=4096)
    data = bytearray(full.read_bytes())
    footer = data[-8 - 29 : -8]  # opcode, length, summary_start, summary_offset_start, crc; then the magic
    assert footer[0] == 0x02
    (summary_start,) = struct.unpack_from("<Q", footer, 9)
    data[summary_start : summary_start + 40] = bytes(b ^ 0xFF for b in data[summary_start : summary_start + 40])
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.warns(TruncatedLogWarning, match="summary section is damaged") as caught:
        msgs = list(read_log(damaged, topics=[TOPIC_TRACKS]))
    assert not any("no footer" in str(w.message) for w in caught)
    assert [m.frame for m in msgs] == [f for _, f, _ in expect[TOPIC_TRACKS]]


_KILLED_WRITER = textwrap.dedent(
    """
    import sys
    from pipeline.mcap_log import McapLogger
    from pipeline.records import Track, s_to_ns
    log = McapLogger(sys.argv[1])
    log.start()
    log.log_config({"run": "killed"})
    f = 0
    while True:
        t = s_to_ns(f / 15.0)
        log.log_image(t, bytes(3000), f)
        log.log_tracks(t, f, [Track(f, t, i, "red", (0.01 * f, 0.1 * i), (0.0, 0.0), True, 0.01) for i in range(8)])
        print(f, flush=True)  # frame f is fully handed to the logger
        f += 1
    """
)


def test_sigkilled_writer_leaves_a_readable_log(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == b"0"
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate(timeout=10)
    last_done = int(out.splitlines()[-2 if not out.endswith(b"\n") else -1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        msgs = list(read_log(path, topics=[TOPIC_TRACKS]))
    assert any(issubclass(w.category, TruncatedLogWarning) for w in caught)
    frames = [m.frame for m in msgs]
    assert frames == list(range(len(frames)))
    # at most one open chunk of frames is lost (the logger closes a chunk every max_chunk_frames frames)
    assert last_done > 20 and len(frames) >= last_done + 1 - McapLogger(path).max_chunk_frames
    n = repair_log(path, path)
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == n
    assert [m.frame for m in read_log(path, topics=[TOPIC_TRACKS])] == frames
    assert next(iter(read_log(path, topics=[TOPIC_CONFIG]))).value["config"] == {"run": "killed"}


def test_input_errors(tmp_path: Path, scene) -> None:
    path, _ = scene
    with pytest.raises(InputError, match="no such"):
        read_log(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(InputError, match="not an MCAP"):
        read_log(junk)
    with pytest.raises(InputError, match="/segments"):
        read_log(path, require=["/detections", "/segments"])
    assert next(iter(read_log(path, require=[TOPIC_DETECTIONS]))).topic == TOPIC_CONFIG
    other = tmp_path / "v99.mcap"
    with McapLogger(other) as log:
        log._json(TOPIC_CONFIG, 0, {"log_format_version": 99, "config": {}})  # a future writer
    with pytest.raises(InputError, match="log_format_version 99"):
        read_log(other)


def test_no_config_channel_is_not_a_project_log(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/other", "json", sid)
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    with pytest.raises(InputError, match="not a boxintent log"):
        read_log(path)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [({"compression": "gzip"}, "compression"), ({"chunk_size": 10}, "chunk_size"),
     ({"max_chunk_frames": 0}, "max_chunk_frames")],
)
def test_bad_parameters(tmp_path: Path, kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        McapLogger(tmp_path / "x.mcap", **kwargs)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_compression_round_trips(tmp_path: Path, compression: str) -> None:
    path = tmp_path / f"{compression}.mcap"
    expect = write_scene(path, n_frames=12, compression=compression)
    got = [(m.t_ns, m.frame, m.value) for m in read_log(path, topics=[TOPIC_DETECTIONS])]
    assert got == expect[TOPIC_DETECTIONS]
    with open(path, "rb") as f:
        chunk_compressions = {ci.compression for ci in make_reader(f).get_summary().chunk_indexes}
    assert chunk_compressions == {"" if compression == "none" else compression}


def test_logging_cost_per_message(tmp_path: Path) -> None:
    """Measures (and prints) the per-message cost of /tracks and /detections with and without views."""
    rng = np.random.default_rng(1)
    frames = [_frame_records(f, rng) for f in range(300)]
    for views in (False, True):
        path = tmp_path / f"bench{views}.mcap"
        with McapLogger(path, views=views, arena=ARENA) as log:
            t0 = time.perf_counter()
            for f, (t, dets, _) in enumerate(frames):
                log.log_detections(t, f, dets * 3)
            t1 = time.perf_counter()
            for f, (t, _, tracks) in enumerate(frames):
                log.log_tracks(t + 1, f, tracks * 3)
            t2 = time.perf_counter()
        n = len(frames)
        print(f"\nviews={views}: detections {1e6 * (t1 - t0) / n:.1f} us/msg, tracks {1e6 * (t2 - t1) / n:.1f} us/msg"
              f" (avg {np.mean([len(d) * 3 for _, d, _ in frames]):.0f} records/msg)")
        assert sum(1 for _ in read_log(path, topics=[TOPIC_TRACKS])) == n


@pytest.mark.parametrize("n_bytes", [8, 40, 300])
def test_cut_before_the_first_chunk_reads_empty(scene, tmp_path: Path, n_bytes: int) -> None:
    path, _ = scene
    cut = tmp_path / "early.mcap"
    _cut(path, cut, n_bytes)
    with pytest.warns(TruncatedLogWarning):
        assert list(read_log(cut)) == []
    assert repair_log(cut, tmp_path / "early_fixed.mcap") == 0
    with open(tmp_path / "early_fixed.mcap", "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 0


def _reference_views(expect: dict[str, list], arena: ArenaCalibration) -> tuple[list, list]:
    """The /camera/annotations and /world (after the arena) messages of `write_scene`, built with
    the generated classes field by field: the oracle for the logger's direct encoding."""
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    rgba = {"red": (0.9, 0.1, 0.1), "green": (0.1, 0.75, 0.2), "blue": (0.15, 0.3, 0.95)}

    def color(name: str, a: float = 1.0) -> Color:
        r, g, b = rgba.get(name, (0.6, 0.6, 0.6))
        return Color(r=r, g=g, b=b, a=a)

    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion

    anns, worlds = [], []
    shown: set[str] = set()
    for (t, _, dets), (_, _, tracks) in zip(expect[TOPIC_DETECTIONS], expect[TOPIC_TRACKS], strict=True):
        ann = ImageAnnotations()
        sides = []
        for d in dets:
            x, y = d.xy_px
            h = 0.5 * np.sqrt(d.area_px)
            sides.append(2 * h)
            square = ann.points.add(type=PointsAnnotation.LINE_LOOP, thickness=2.0, outline_color=color(d.color))
            square.timestamp.FromNanoseconds(t)
            for px, py in ((x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)):
                square.points.add(x=px, y=py)
            centre = ann.points.add(type=PointsAnnotation.POINTS, thickness=4.0, outline_color=color(d.color))
            centre.timestamp.FromNanoseconds(t)
            centre.points.add(x=x, y=y)
        side = float(np.median(sides)) * arena.m_per_px
        for tr in tracks:
            (px, py), = arena.world_to_px(np.array([tr.xy_m]))
            text = ann.texts.add(text=str(tr.track_id), font_size=14.0, text_color=color(tr.color))
            text.timestamp.FromNanoseconds(t)
            text.position.x, text.position.y = px + 6.0, py - 6.0
            text.background_color.a = 0.6
        anns.append(ann)
        update = SceneUpdate()
        ids = {f"track/{tr.track_id}" for tr in tracks}
        for gone in sorted(shown - ids):
            update.deletions.add(type=SceneEntityDeletion.MATCHING_ID, id=gone).timestamp.FromNanoseconds(t)
        shown = ids
        for tr in tracks:
            entity = update.entities.add(frame_id="world", id=f"track/{tr.track_id}")
            entity.timestamp.FromNanoseconds(t)
            cube = entity.cubes.add(color=color(tr.color, 1.0 if tr.visible else 0.35))
            cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = *tr.xy_m, side / 2
            cube.pose.orientation.w = 1.0
            cube.size.x = cube.size.y = cube.size.z = side
            label = entity.texts.add(text=str(tr.track_id), billboard=True, font_size=14.0, scale_invariant=True,
                                     color=color(""))
            label.pose.position.x, label.pose.position.y, label.pose.position.z = *tr.xy_m, side
            label.pose.orientation.w = 1.0
        worlds.append(update)
    return anns, worlds


def test_views_equal_the_messages_the_generated_classes_build(scene) -> None:
    path, expect = scene
    with open(path, "rb") as f:
        raw: dict[str, list] = {}
        for _, c, m in make_reader(f).iter_messages():
            raw.setdefault(c.topic, []).append(m.data)
    anns, worlds = _reference_views(expect, ARENA)
    got_anns = [ImageAnnotations.FromString(d) for d in raw[TOPIC_ANNOTATIONS]]
    got_worlds = [SceneUpdate.FromString(d) for d in raw[TOPIC_WORLD][1:]]  # [0]: the arena
    assert len(got_anns) == len(anns) and len(got_worlds) == len(worlds)
    for got, want in zip(got_anns + got_worlds, anns + worlds, strict=True):
        assert got == want, (got, want)


def test_track_leaving_is_deleted_from_the_scene(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    tr = [Track(0, 0, i, "red", (0.1 * i, 0.0), (0.0, 0.0), True, 0.01) for i in range(3)]
    with McapLogger(path, arena=ARENA) as log:
        log.log_config({}, model=None)
        log.log_tracks(0, 0, tr)
        log.log_tracks(10**8, 1, tr[:1])
    with open(path, "rb") as f:
        worlds = [SceneUpdate.FromString(m.data) for _, c, m in make_reader(f).iter_messages(topics=[TOPIC_WORLD])]
    last = worlds[-1]
    assert sorted(d.id for d in last.deletions) == ["track/1", "track/2"]
    assert [e.id for e in last.entities] == ["track/0"]
    assert last.deletions[0].timestamp.ToNanoseconds() == 10**8


@pytest.mark.parametrize("max_chunk_frames", [1, 3])
def test_read_order_and_filters_match_the_mcap_reader(tmp_path: Path, max_chunk_frames: int) -> None:
    # Features are logged at observation times earlier than the frame being written, so chunks
    # overlap in time: the log-time order must merge them as the mcap library does.
    path = tmp_path / "run.mcap"
    write_scene(path, n_frames=30, max_chunk_frames=max_chunk_frames)
    with McapLogger(tmp_path / "late.mcap", max_chunk_frames=max_chunk_frames) as log:
        log.log_config({}, model=None)
        for f in range(30):
            t = s_to_ns(f / FPS)
            log.log_tracks(t, f, [])
            if f % 4 == 3:
                log.log_features(t - s_to_ns(1.5 / FPS), Observation(0, np.arange(2.0)), ("a", "b"))
    for log_path in (path, tmp_path / "late.mcap"):
        for topics, start, end in ((None, None, None), ([TOPIC_TRACKS, TOPIC_FEATURES], None, None),
                                   ([TOPIC_DETECTIONS], s_to_ns(0.5), s_to_ns(1.5)), (None, s_to_ns(0.4), None)):
            with open(log_path, "rb") as f:
                want = [(c.topic, m.log_time, m.sequence) for _, c, m in make_reader(f).iter_messages(
                    topics=topics, starting_at=start, ending_before=end)]
            got = [(m.topic, m.t_ns) for m in read_log(log_path, topics=topics, start_ns=start, end_ns=end)]
            assert got == [w[:2] for w in want]
            assert want or (log_path.name == "late.mcap" and topics == [TOPIC_DETECTIONS])
