"""`replay_log` in-process: the re-written log carries the same records as the source log."""

from __future__ import annotations

from pathlib import Path

from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from pipeline.mcap_log import (
    TOPIC_ACTIVE,
    TOPIC_ANNOTATIONS,
    TOPIC_DETECTIONS,
    TOPIC_PUSHES,
    TOPIC_TRACKS,
    TOPIC_WORLD,
    read_log,
)
from pipeline.replay import replay_log


def _by_topic(path: Path, topics: list[str]) -> dict[str, list]:
    out: dict[str, list] = {t: [] for t in topics}
    for msg in read_log(path, topics=topics):
        out[msg.topic].append(msg)
    return out


def test_replay_from_detections_relogs_every_stage_as_the_run_did(processed_short_scene, tmp_path):
    out = tmp_path / "replay"
    replay_log(processed_short_scene / "run.mcap", start="detections", out_dir=out, quiet=True)
    topics = [TOPIC_DETECTIONS, TOPIC_TRACKS, TOPIC_PUSHES, TOPIC_ACTIVE, TOPIC_ANNOTATIONS, TOPIC_WORLD]
    src = _by_topic(processed_short_scene / "run.mcap", topics)
    dst = _by_topic(out / "run.mcap", topics)
    assert src[TOPIC_DETECTIONS] and src[TOPIC_TRACKS]
    # Detections are copied from the source log: the very bytes, at the same times and frames.
    assert [(m.t_ns, m.frame, m.data) for m in dst[TOPIC_DETECTIONS]] == [
        (m.t_ns, m.frame, m.data) for m in src[TOPIC_DETECTIONS]
    ]
    for topic in (TOPIC_TRACKS, TOPIC_PUSHES, TOPIC_ACTIVE):
        assert [(m.t_ns, m.frame, m.value) for m in dst[topic]] == [(m.t_ns, m.frame, m.value) for m in src[topic]]
    for topic, cls in ((TOPIC_ANNOTATIONS, ImageAnnotations), (TOPIC_WORLD, SceneUpdate)):
        assert len(dst[topic]) == len(src[topic])
        for a, b in zip(dst[topic], src[topic], strict=True):
            assert a.t_ns == b.t_ns and cls.FromString(a.data) == cls.FromString(b.data)
