"""`replay_log` in-process: the re-written log carries the same records as the source log."""

from __future__ import annotations

from pathlib import Path

import pytest
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from pipeline.mcap_format import (
    TOPIC_ACTIVE,
    TOPIC_ANNOTATIONS,
    TOPIC_DETECTIONS,
    TOPIC_PUSHES,
    TOPIC_TRACKS,
    TOPIC_WORLD,
)
from pipeline.mcap_read import read_log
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


def test_a_log_made_before_the_pixel_floor_replays_as_it_was_made(processed_short_scene, tmp_path):
    # Its [push] section has no rest_radius_px: the replay must not switch the floor on behind its back.
    from pipeline.replay import logged_run
    from tests.log_rewrite import rewrite_log

    def drop_key(value):
        value["config"]["pipeline"]["push"].pop("rest_radius_px")

    old = rewrite_log(processed_short_scene / "run.mcap", tmp_path / "old.mcap", edit={"/config": drop_key})
    assert logged_run(old)[0]["push"]["rest_radius_px"] == 0.0
    assert logged_run(processed_short_scene / "run.mcap")[0]["push"]["rest_radius_px"] == 2.0
    out = tmp_path / "replay"
    replay_log(old, start="tracks", out_dir=out, quiet=True)
    replayed = next(iter(read_log(out / "run.mcap", topics=["/config"]))).value
    assert replayed["config"]["pipeline"]["push"]["rest_radius_px"] == 0.0


def test_a_log_made_before_the_hidden_rest_likelihood_replays_as_it_was_made(processed_short_scene, tmp_path):
    from pipeline.config import config_from_dict
    from pipeline.replay import logged_run
    from tests.log_rewrite import rewrite_log

    def drop_key(value):
        value["config"]["pipeline"]["tracking"].pop("hidden_rest_weight")

    old = rewrite_log(processed_short_scene / "run.mcap", tmp_path / "old.mcap", edit={"/config": drop_key})
    assert config_from_dict(logged_run(old)[0]).tracking.hidden_rest_weight == 0.0
    assert config_from_dict(logged_run(processed_short_scene / "run.mcap")[0]).tracking.hidden_rest_weight == 0.5


@pytest.mark.parametrize(("section", "key", "then", "now"), [
    ("push", "min_round_trip_m", 0.0, 0.2),  # round trips were jitter
    ("detection", "white_balance", False, True),  # no floor balance
    ("detection", "warm_split_sse_tol", -1.0, 0.15),  # every merged blob split cold
    ("detection", "cap_split_at_counts", False, True),  # splits not capped at the tracker's counts
    ("detection", "partial_below_area", 0.0, 0.9),  # no partial views' hulls in the log
    ("detection", "whole_split_sse_tol", -1.0, 0.15),  # covered merged blobs split by k-means alone
    ("tracking", "use_partial_views", False, True),  # partial views measured at their centroids
    ("push", "max_excursion_s", 60.0, 1.5),  # far spells skipped up to min_rest_s (what 60 s gives)
    ("intent", "hold_after_completion", False, True),  # the belief followed the decoder through completions
])
def test_a_log_made_before_a_later_key_loads_with_the_value_it_was_made_with(
        processed_short_scene, tmp_path, section, key, then, now):
    from pipeline.config import config_from_dict
    from pipeline.replay import logged_run
    from tests.log_rewrite import rewrite_log

    def drop_key(value):
        value["config"]["pipeline"][section].pop(key)

    old = rewrite_log(processed_short_scene / "run.mcap", tmp_path / "old.mcap", edit={"/config": drop_key})
    assert getattr(getattr(config_from_dict(logged_run(old)[0]), section), key) == then
    assert getattr(getattr(config_from_dict(logged_run(processed_short_scene / "run.mcap")[0]), section), key) == now


def test_a_coarse_view_replays_with_the_same_pixel_floor(tmp_path):
    # 320x240 with a 2 m arena: ~2 cm a pixel, so the rest radius is raised to its pixel floor; the
    # replay takes the view's scale from the logged calibration and must find the very same pushes.
    from pipeline.process import process_video
    from recordings.synth import synth_scene
    from tracking.push_detection import PushParams

    scene = tmp_path / "scene"
    synth_scene(scene, seed=5, goals=1, size=(320, 240), fps=10.0, boxes_per_color="2", arena_radius_m=2.0,
                progress=False)
    run = tmp_path / "run"
    process_video(scene / "scene.mp4", out_dir=run, arena_radius_m=2.0, progress=False, log_images_every=0)
    arena = next(iter(read_log(run / "run.mcap", topics=["/arena"]))).value
    assert PushParams().at_scale(arena.m_per_px) != PushParams()  # the floor is on in this view
    for start in ("detections", "tracks"):
        out = tmp_path / start
        replay_log(run / "run.mcap", start=start, out_dir=out, quiet=True)
        for name in ("pushes.csv", "tracks.csv", "timeline.csv"):
            assert (out / name).read_bytes() == (run / name).read_bytes(), (start, name)


def test_the_run_logs_the_measured_box_side_and_replays_with_it(processed_short_scene, short_scene, tmp_path):
    from models.dataset import truth_box_side_m
    from pipeline.replay import logged_box_side_m, logged_run
    from recordings.truth import load_truth
    from tests.log_rewrite import rewrite_log

    side = logged_box_side_m(logged_run(processed_short_scene / "run.mcap")[1])
    true_side = truth_box_side_m(load_truth(short_scene / "truth.json"))
    # The learned side is the coloured square's, a little inside the drawn box (outline, blur).
    assert side is not None and 0.9 * true_side <= side <= 1.05 * true_side

    def forget_side(value):
        value["config"]["run"].pop("box_side_m")

    old = rewrite_log(processed_short_scene / "run.mcap", tmp_path / "old.mcap", edit={"/config": forget_side})
    assert logged_box_side_m(logged_run(old)[1]) is None
    new_out, old_out = tmp_path / "new", tmp_path / "old"
    replay_log(processed_short_scene / "run.mcap", start="tracks", out_dir=new_out, quiet=True)
    with pytest.warns(UserWarning, match="no box side"):
        replay_log(old, start="tracks", out_dir=old_out, quiet=True)
    def features(log):
        return [m.value.observation.values.tolist() for m in read_log(log, topics=["/features"])]

    assert features(new_out / "run.mcap") == features(processed_short_scene / "run.mcap")
    # Without the side the grouping threshold is the one in arena radii: other features.
    assert features(old_out / "run.mcap") != features(new_out / "run.mcap")


def test_a_box_side_in_the_config_is_used_as_given(short_scene):
    import dataclasses

    from pipeline.config import PipelineConfig
    from pipeline.process import calibrate, measure_box_side_m
    from pipeline.video import probe_video

    config = PipelineConfig.defaults()
    info = probe_video(short_scene / "scene.mp4")
    arena = calibrate(info, arena_px=None, arena_radius_m=1.5, config=config)
    given = config.replace(tracking=dataclasses.replace(config.tracking, box_side_m=0.2))
    assert measure_box_side_m(info, arena, given) == 0.2
    assert measure_box_side_m(info, arena, config) != 0.2


def test_a_box_side_in_the_replay_config_wins_over_the_logged_one(processed_short_scene, short_scene, tmp_path):
    """As in `process`, a side given in the configuration is the one the features use, and the new
    log records it: replaying the default run's detections with it gives the features of a run
    made with it (the detections do not depend on it inside the detector's learning window)."""
    from pipeline import cli
    from pipeline.config import load_config
    from pipeline.replay import logged_box_side_m, logged_run

    learned = logged_box_side_m(logged_run(processed_short_scene / "run.mcap")[1])
    cfg = tmp_path / "side.toml"
    cfg.write_text(f"[tracking]\nbox_side_m = {0.85 * learned:.5f}\n")
    run = tmp_path / "run"
    args = ["process", str(short_scene / "scene.mp4"), "--out", str(run), "--config", str(cfg), "--quiet"]
    assert cli.main([*args, "--log-images", "0"]) == 0
    replayed = tmp_path / "replayed"
    replay_log(processed_short_scene / "run.mcap", start="detections", out_dir=replayed, config=load_config(cfg),
               quiet=True)

    def features(log):
        return [m.value.observation.values.tolist() for m in read_log(log, topics=["/features"])]

    assert features(replayed / "run.mcap") == features(run / "run.mcap")
    assert features(replayed / "run.mcap") != features(processed_short_scene / "run.mcap")
    assert logged_box_side_m(logged_run(replayed / "run.mcap")[1]) == pytest.approx(0.85 * learned, abs=1e-5)


def test_a_replay_without_a_log_may_write_into_the_logs_own_folder(tmp_path, processed_short_scene):
    # Without an MCAP of its own the replay writes no run.mcap, so the log it reads is safe there.
    import shutil

    from pipeline.replay import replay_log

    here = tmp_path / "run"
    shutil.copytree(processed_short_scene, here)
    before = (here / "run.mcap").read_bytes()
    replay_log(here / "run.mcap", start="tracks", out_dir=here, force=True, write_mcap=False, quiet=True)
    assert (here / "run.mcap").read_bytes() == before


@pytest.mark.parametrize(
    ("start", "section", "change", "warned"),
    [
        ("features", "push", {"min_rest_s": 1.0}, True),
        ("tracks", "tracking", {"init_s": 5.0}, True),
        ("tracks", "push", {"min_rest_s": 1.0}, False),
        ("detections", "push", {"min_rest_s": 1.0}, False),
    ],
)
def test_a_section_the_replay_does_not_rerun_keeps_the_logs_settings(
    start, section, change, warned, processed_short_scene, tmp_path
):
    import dataclasses
    import warnings

    from pipeline.config import config_from_dict
    from pipeline.mcap_format import TOPIC_CONFIG

    logged = next(read_log(processed_short_scene / "run.mcap", topics=[TOPIC_CONFIG])).value["config"]
    original = config_from_dict(logged["pipeline"])
    changed = original.replace(**{section: dataclasses.replace(getattr(original, section), **change)})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        replay_log(processed_short_scene / "run.mcap", start=start, out_dir=tmp_path / "r", config=changed, quiet=True)
    said = [str(w.message) for w in caught if f"[{section}]" in str(w.message)]
    assert bool(said) == warned, said
    written = next(read_log(tmp_path / "r" / "run.mcap", topics=[TOPIC_CONFIG])).value["config"]["pipeline"]
    used = original if warned else changed
    assert written[section] == config_from_dict(written).to_dict()[section] == used.to_dict()[section]


def _model_warnings(caught) -> list[str]:
    texts = [str(w.message) for w in caught]
    return [t for t in texts if "the log was made with" in t or "model has changed" in t]


def test_a_replay_says_when_its_model_is_not_the_one_the_log_was_made_with(processed_short_scene, tmp_path):
    import shutil
    import warnings

    from pipeline.model_io import DEFAULT_MODEL_PATH
    from tests.log_rewrite import rewrite_log

    log = processed_short_scene / "run.mcap"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        replay_log(log, start="features", out_dir=tmp_path / "same", quiet=True)
    assert _model_warnings(caught) == []  # the shipped model, unchanged since the run

    # The same weights under another name are the same model (judged on the file's contents).
    copy = tmp_path / "copy.npz"
    shutil.copyfile(DEFAULT_MODEL_PATH, copy)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        replay_log(log, start="features", out_dir=tmp_path / "copy", model_path=copy, quiet=True)
    assert _model_warnings(caught) == []

    def made_with_another(value):
        value["model"].update(path="my_model.npz", sha256="0" * 64)

    other = rewrite_log(log, tmp_path / "other.mcap", edit={"/config": made_with_another})
    with pytest.warns(UserWarning, match=r"made with the model my_model.npz, this replay uses the shipped model "
                                         r"\(pass --model my_model.npz"):
        replay_log(other, start="features", out_dir=tmp_path / "other", quiet=True)

    def shipped_model_since_retrained(value):
        value["model"]["sha256"] = "0" * 64

    retrained = rewrite_log(log, tmp_path / "retrained.mcap", edit={"/config": shipped_model_since_retrained})
    with pytest.warns(UserWarning, match="the shipped model has changed since the log was made"):
        replay_log(retrained, start="features", out_dir=tmp_path / "retrained", quiet=True)

    def made_with_the_copy_since_changed(value):
        value["model"].update(path=str(copy), sha256="0" * 64)

    changed = rewrite_log(log, tmp_path / "changed.mcap", edit={"/config": made_with_the_copy_since_changed})
    with pytest.warns(UserWarning, match=f"the model {copy} has changed since the log was made"):
        replay_log(changed, start="features", out_dir=tmp_path / "changed", model_path=copy, quiet=True)
