"""`boxintent replay`: re-run the stages downstream of a logged one, without the video.

    --from detections   tracker, push detection, features, CRF
    --from tracks       push detection, features, CRF
    --from features     CRF only (tracks and pushes are copied from the log)

With the log's own configuration and the same version of the stages, the outputs equal the
original run's exactly: the same records go through the same deterministic stages in the same
order. A log written by an earlier version replays with the keys it predates set as it was made
(`KEYS_LOGGED_SINCE`), but a changed rule without a key of its own (such as how the tracker
holds a partly covered box) gives today's tracks.
"""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig, config_from_dict
from pipeline.downstream import DownstreamStages, StepOutput
from pipeline.errors import ConfigError, InputError
from pipeline.model_io import changed_model_warning, load_model, model_identity
from pipeline.outputs import clear_earlier_results, prepare_out_dir, run_writes
from pipeline.process import RunSummary, check_box_side, deferred_sigint, finish_outputs, report_run
from pipeline.records import NS_PER_S
from pipeline.sinks import RunSinks

STARTS = ("detections", "tracks", "features")
# The configuration sections each start re-runs; the others acted before the logged records were made.
REPLAYED_SECTIONS = {
    "detections": ("tracking", "push", "features", "intent"),
    "tracks": ("push", "features", "intent"),
    "features": ("intent",),
}
UPSTREAM_SECTIONS = ("arena", "detection", "tracking", "push", "features", "intent")


# Keys added after logs were first written, with the value that reproduces how such a log was made
# (a missing key would otherwise load as today's default and change the replayed outputs).
KEYS_LOGGED_SINCE: dict[str, dict[str, object]] = {
    # the rest radius's pixel floor; round trips; arrivals inside a hidden spell; hidden spells as rest;
    # far spells skipped before a rest up to min_rest_s (what excursion_s gives for any min_rest_s)
    "push": {"rest_radius_px": 0.0, "min_round_trip_m": 0.0, "arrival_by_last_speed": False,
             "hidden_rest_max_s": 0.0, "max_excursion_s": 60.0},
    # the reported belief followed the decoder through completions
    "intent": {"hold_after_completion": False},
    # the likelihood of a hidden still box standing where it was; partial views' completed centres;
    # coasts stopped at contact
    "tracking": {"hidden_rest_weight": 0.0, "use_partial_views": False, "coast_contact_sides": 0.0},
    "detection": {
        "white_balance": False, "warm_split_sse_tol": -1.0, "cap_split_at_counts": False, "partial_below_area": 0.0,
        "whole_split_sse_tol": -1.0,
    },
}


def logged_run(log_path: Path) -> tuple[dict, dict, object, dict]:
    """(pipeline config dict, run info, arena calibration, model identity) recorded in a log; keys the
    log predates are filled with the values it was made with (`KEYS_LOGGED_SINCE`); the model identity
    (`model_identity`) is {} when the log has none."""
    from pipeline.mcap_format import TOPIC_ARENA, TOPIC_CONFIG
    from pipeline.mcap_read import read_log

    config = run = arena = model = None
    for msg in read_log(log_path, topics=[TOPIC_CONFIG, TOPIC_ARENA], require=[TOPIC_ARENA]):
        if msg.topic == TOPIC_CONFIG and config is None:
            body = msg.value.get("config", {})
            config, run, model = body.get("pipeline"), body.get("run", {}), msg.value.get("model")
        elif msg.topic == TOPIC_ARENA and arena is None:
            arena = msg.value
        if config is not None and arena is not None:
            break
    if not isinstance(config, dict) or arena is None:
        raise InputError(f"{log_path}: log has no pipeline configuration or arena calibration; not a `process` log?")
    for section, keys in KEYS_LOGGED_SINCE.items():
        if isinstance(config.get(section), dict):
            config[section] = {**keys, **config[section]}
    return config, run or {}, arena, model if isinstance(model, dict) else {}


def logged_box_side_m(run: dict) -> float | None:
    """The box side a run measured (its run info), None in logs made before it was recorded, which
    then replay with the grouping threshold in arena radii, as they were made."""
    value = run.get("box_side_m")
    if isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and value > 0):
        return None
    return float(value)


def replay_log(
    log_path: Path,
    *,
    start: str,
    out_dir: Path,
    config: PipelineConfig | None = None,
    model_path: Path | None = None,
    force: bool = False,
    write_mcap: bool = True,
    quiet: bool = False,
    config_path: Path | None = None,
) -> RunSummary:
    """`config_path`: the file `config` came from, which the outputs must not overwrite."""
    from pipeline.mcap_format import (
        TOPIC_ACTIVE,
        TOPIC_DETECTIONS,
        TOPIC_FEATURES,
        TOPIC_IMAGE,
        TOPIC_PUSHES,
        TOPIC_TRACKS,
    )
    from pipeline.mcap_read import read_log

    if start not in STARTS:
        raise InputError(f"--from must be one of {STARTS}, got {start!r}")
    logged_config, run, arena, logged_model = logged_run(Path(log_path))
    if config is None:
        try:
            config = config_from_dict(logged_config)
        except ConfigError as exc:
            # A log written by another version of the tool may hold keys this version does not know.
            raise ConfigError(
                f"{log_path}: the configuration recorded in the log does not load here ({exc}); "
                "pass --config FILE"
            ) from None
    else:
        config = _upstream_as_logged(config, logged_config, start, log_path)
    model = load_model(model_path, config)
    changed = changed_model_warning(logged_model, model_path)
    if changed is not None:
        warnings.warn(f"{log_path}: {changed}; its intent outputs may differ from the run's", stacklevel=2)
    topic = {"detections": TOPIC_DETECTIONS, "tracks": TOPIC_TRACKS, "features": TOPIC_FEATURES}[start]
    # Besides what the replay starts from, what it does not re-make is copied into the new log, so
    # that the log shows what the source run's did: its images, and its detections, tracks and
    # pushes (active and finished) when the replay starts after them.
    copied = [TOPIC_IMAGE] + ([TOPIC_DETECTIONS] if start != "detections" else [])
    topics = [topic, *copied] + ([TOPIC_TRACKS, TOPIC_PUSHES, TOPIC_ACTIVE] if start == "features" else [])
    # read_log checks the channels at once: a log without the start's channel fails before any output.
    messages = read_log(log_path, topics=topics, require=[topic])
    radius_m = float(run.get("arena_radius_m", arena.radius_m))
    given = config.tracking.box_side_m
    if given is not None and start != "features":
        check_box_side(float(given), radius_m)
    # The log is an input like the others: with --force, any output named as it (run.mcap, or a log
    # renamed tracks.csv) would be truncated before it is read.
    out_dir = prepare_out_dir(
        out_dir,
        force=force,
        inputs=(Path(log_path), model_path, config_path),
        writes=run_writes(write_mcap=write_mcap),
    )
    # As in `process`: a side given in the configuration is the user's own measurement and wins
    # over the one the source run measured.
    box_side_m = float(given) if given is not None and start != "features" else logged_box_side_m(run)
    if box_side_m is None and start != "features" and config.features.eps_group_sides > 0:
        warnings.warn(
            f"{log_path}: the log records no box side (made before it was measured, or not learned); the "
            f"grouping threshold is features.eps_group_r = {config.features.eps_group_r} arena radii, as it was made",
            stacklevel=2,
        )
    stages = DownstreamStages(
        config, arena_radius_m=radius_m, model=model, m_per_px=arena.m_per_px, box_side_m=box_side_m
    )
    clear_earlier_results(out_dir, run_writes(write_mcap=True), inputs=(Path(log_path), model_path, config_path))
    sinks = RunSinks(
        out_dir,
        write_mcap=write_mcap,
        log_images_every=0,
        rerun_spawn=False,
        rrd_path=None,
        run_info={**run, "command": f"replay --from {start}", "source_log": str(log_path), "box_side_m": box_side_m},
        config=config.to_dict(),
        model_info=model_identity(model, model_path),
        arena=arena,
        feature_names=list(stages.features.names),
        # The source run's drawing rate, so that the replayed log holds the same views.
        views_every_frames=_logged_views_every(run),
    )
    summary = RunSummary(
        arena=arena,
        fps=float(run.get("fps", 0.0)),
        colors=tuple(c.name for c in config.detection.colors),
        # From features the tracks are not re-made: nothing to count.
        track_colors=None if start == "features" else {},
    )
    last_t_ns = None
    # --from features: a frame's tracks wait for its active pushes, logged right after them.
    held: StepOutput | None = None
    with deferred_sigint() as stop_requested:
        try:
            for msg in messages:
                if msg.topic == TOPIC_IMAGE:
                    sinks.write_image(msg.frame, msg.t_ns, msg.value)
                    continue
                if msg.topic == TOPIC_DETECTIONS and start != "detections":
                    sinks.write_detections(msg.frame, msg.t_ns, msg.value, encoded=msg.data)
                    continue
                if start == "detections":
                    sinks.write_detections(msg.frame, msg.t_ns, msg.value, encoded=msg.data)
                    steps = stages.on_detections(msg.value, frame=msg.frame, t_ns=msg.t_ns)
                elif start == "tracks":
                    steps = [stages.on_tracks(msg.value, frame=msg.frame, t_ns=msg.t_ns)]
                else:
                    _check_logged_features(msg, n_features=model.n_features_, log_path=log_path)
                    if msg.topic == TOPIC_ACTIVE:
                        if held is not None and held.t_ns == msg.t_ns:
                            held.active = list(msg.value)
                        steps = []
                    else:
                        steps = [_copy_step(stages, msg)]
                    if held is not None:
                        steps.insert(0, held)  # older than this message: out first
                        held = None
                    if msg.topic == TOPIC_TRACKS:
                        held = steps.pop()
                for step in steps:
                    sinks.write_step(step)
                    summary.add(step)
                if msg.frame is not None:
                    summary.frames = msg.frame + 1
                    last_t_ns = msg.t_ns
                # A frame's tracks held for its active pushes: stop after those, one message on.
                if stop_requested() and not (held is not None and msg.topic == TOPIC_TRACKS):
                    summary.interrupted = True
                    break
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            try:
                if held is not None:
                    sinks.write_step(held)
                    summary.add(held)
            finally:
                ending = last_t_ns if start != "features" else None
                finish_outputs(stages, sinks, summary, last_t_ns=ending)
        if not quiet:
            report_run(summary, out_dir, truth=None)
        else:
            print(f"replayed {summary.frames} frames from {start}", file=sys.stderr)
    return summary


def _upstream_as_logged(config: PipelineConfig, logged_config: dict, start: str, log_path: Path) -> PipelineConfig:
    """`config` with the sections the replay does not re-run taken from the log, as they were made.

    Otherwise the new log's /config would claim settings that made none of its records (a changed
    [push] section replayed --from features). A differing section is named in a warning.
    """
    try:
        logged = config_from_dict(logged_config)
    except ConfigError:
        return config  # a log of another version: nothing to compare with, the given file is used
    kept = [name for name in UPSTREAM_SECTIONS if name not in REPLAYED_SECTIONS[start]]
    differing = [name for name in kept if getattr(config, name) != getattr(logged, name)]
    if differing:
        sections = ", ".join(f"[{name}]" for name in differing)
        # Detection runs on the video's frames: no log holds what it would start from.
        where_applied = "process the video again" if "detection" in differing else "replay from an earlier stage"
        them = "it" if len(differing) == 1 else "them"
        warnings.warn(
            f"replay --from {start} does not re-run {sections}: the log's settings are kept for {them} "
            f"({where_applied} to apply {them})",
            stacklevel=3,
        )
    return config.replace(**{name: getattr(logged, name) for name in kept})


def _logged_views_every(run: dict) -> int | None:
    """The `views_every_frames` a log's run info records; None (the default rate) if it has none."""
    value = run.get("views_every_frames")
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 1 else None


def _check_logged_features(msg, *, n_features: int, log_path: Path) -> None:
    """InputError unless a logged /features vector is one the model can read: `n_features` finite
    values. The model was checked against the log's [features] section, so another length means the
    log's vectors do not match its own configuration (an edited or damaged log)."""
    from pipeline.mcap_format import TOPIC_FEATURES

    if msg.topic != TOPIC_FEATURES:
        return
    values = msg.value.observation.values
    where = f"{log_path}: the {TOPIC_FEATURES} message at {msg.t_ns / NS_PER_S:.2f} s"
    if values.shape != (n_features,):
        raise InputError(
            f"{where} holds {values.size} values, the model expects {n_features}: the log's feature vectors "
            "do not match the model (nor the log's own [features] settings); replay --from tracks re-makes them"
        )
    if not np.isfinite(values).all():
        raise InputError(f"{where} holds non-finite values; replay --from tracks re-makes the features")


def _copy_step(stages: DownstreamStages, msg) -> StepOutput:
    """--from features: decode logged observations; pass logged tracks and pushes through."""
    from pipeline.mcap_format import TOPIC_FEATURES, TOPIC_PUSHES

    if msg.topic == TOPIC_FEATURES:
        out = StepOutput(frame=-1, t_ns=msg.t_ns, observations=[msg.value.observation])
        estimate = stages.on_observation(msg.value.observation)
        out.estimates = [estimate] if estimate is not None else []
        return out
    if msg.topic == TOPIC_PUSHES:
        return StepOutput(frame=-1, t_ns=msg.t_ns, finished_pushes=list(msg.value))
    return StepOutput(frame=msg.frame, t_ns=msg.t_ns, tracks=list(msg.value))
