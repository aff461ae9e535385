"""Run sinks: the views' default drawing rate, and tracks.csv rows as csv.writer spells them."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from pipeline.csv_sinks import TRACKS_HEADER, TracksCsv
from pipeline.mcap_format import TOPIC_CONFIG
from pipeline.mcap_read import read_log
from pipeline.records import ArenaCalibration, Track
from pipeline.sinks import RunSinks, views_every_for


@pytest.mark.parametrize(
    "fps, rate_hz, want", [(15.0, 2.0, 8), (30.0, 2.0, 15), (10.0, 2.0, 5), (1.0, 2.0, 1), (0.0, 2.0, 1)]
)
def test_views_default_to_one_per_observation(fps, rate_hz, want):
    assert views_every_for(fps, rate_hz) == want


def test_run_sinks_record_the_views_rate_they_used(tmp_path):
    arena = ArenaCalibration(320.0, 240.0, 200.0, 1.5)
    sinks = RunSinks(tmp_path, write_mcap=True, log_images_every=0, rerun_spawn=False, rrd_path=None,
                     run_info={"fps": 24.0}, config={"features": {"rate_hz": 4.0}}, model_info={},
                     arena=arena, feature_names=[])
    sinks.close()
    run = next(read_log(tmp_path / "run.mcap", topics=[TOPIC_CONFIG])).value["config"]["run"]
    assert run["views_every_frames"] == 6 and sinks.mcap.views_every_frames == 6


def _csv_module_rows(tracks) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRACKS_HEADER)
    for t in tracks:
        w.writerow((t.frame, f"{t.t_ns / 1e9:.6f}", t.track_id, t.color, f"{t.xy_m[0]:.5f}", f"{t.xy_m[1]:.5f}",
                    f"{t.v_mps[0]:.5f}", f"{t.v_mps[1]:.5f}", int(t.visible)))
    return buf.getvalue()


def test_tracks_csv_is_what_csv_writer_writes(tmp_path):
    rng = np.random.default_rng(3)
    tracks = [
        Track(f, int(rng.integers(0, 10**12)), i, color, tuple(rng.normal(size=2) * 10.0 ** rng.integers(-7, 3)),
              (float(rng.normal()), -0.0), bool(rng.integers(2)), 0.01)
        for f in range(30) for i, color in enumerate(["red", "blue", "dark,green", 'say "hi"', "two\nlines"])
    ]
    tracks.append(Track(np.int64(30), 10**9, np.int64(7), "red", (np.float64(0.5), float("nan")),
                        (float("inf"), 1e-9), np.bool_(True), 0.01))
    path = tmp_path / "tracks.csv"
    with TracksCsv(path) as sink:
        for f in range(31):
            sink.write([t for t in tracks if t.frame == f])
    assert path.read_text() == _csv_module_rows(tracks)
    assert sink.rows == len(tracks)


def test_rerun_gets_the_end_of_stream_push_and_each_estimate_at_its_observations_frame(tmp_path):
    from rerun.chunk import RrdReader

    from pipeline.downstream import StepOutput
    from pipeline.records import IntentEstimate, Observation, PushEvent

    arena = ArenaCalibration(320.0, 240.0, 200.0, 1.5)
    rrd = tmp_path / "run.rrd"
    sinks = RunSinks(tmp_path, write_mcap=False, log_images_every=0, rerun_spawn=False, rrd_path=rrd,
                     run_info={"fps": 10.0}, config={"features": {"rate_hz": 2.0}}, model_info={},
                     arena=arena, feature_names=[])
    ns = 100_000_000  # one frame at 10 fps
    for f in range(12):
        step = StepOutput(frame=f, t_ns=f * ns, tracks=[Track(f, f * ns, 0, "red", (0.1, 0.2), (0.0, 0.0), True, 0.01)])
        if f in (1, 6, 11):  # observations at 0, 0.5 and 1.0 s come with the frame after them
            t = (f - 1) * ns
            step.observations = [Observation(t, np.zeros(1))]
            step.estimates = [IntentEstimate(t, "to-line", (0.6, 0.2, 0.2))]
        sinks.write_step(sinks_step := step)
    assert sinks_step.frame == 11
    push = PushEvent(0, "red", 2 * ns, 9 * ns, (0.0, 0.0), (0.1, 0.2))
    sinks.write_step(StepOutput(frame=-1, t_ns=11 * ns, finished_pushes=[push]))
    sinks.close()
    intent_frames, events = [], 0
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/intent/p/to-line" and "frame" in chunk.timeline_names:  # not the static style
            intent_frames += batch.column("frame").to_pylist()
        if chunk.entity_path == "/events":
            events += batch.num_rows
    assert sorted(intent_frames) == [0, 5, 10]
    assert events == 1
