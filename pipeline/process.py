"""`boxintent process`: one video file in, tracks, pushes and an on-line intent timeline out.

This module is the edge where I/O happens: it decodes the video, calibrates the arena, runs
the detector and the downstream stages frame by frame, and hands every stage's records to the
sinks (CSV files, the MCAP log, rerun). A user mistake raises BoxIntentError; an interrupted
or cut-short run still finishes every output for the part it processed.
"""

from __future__ import annotations

import math
import signal
import sys
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig, load_config
from pipeline.csv_sinks import write_headers
from pipeline.downstream import DownstreamStages, StepOutput
from pipeline.errors import BoxIntentError, ConfigError, InputError
from pipeline.model_io import load_model, model_identity
from pipeline.outputs import (
    clear_earlier_results,
    prepare_out_dir,
    prepare_out_file,
    removed_if_left_empty,
    run_writes,
)
from pipeline.records import NS_PER_S, ArenaCalibration, IntentEstimate
from pipeline.report import format_box_counts, format_scene, format_segments, label_segments, plot_timeline
from pipeline.sinks import RunSinks, views_every_for
from pipeline.video import VideoFrameSizeChanged, probe_video, read_frames
from tracking.detection import BALANCE_MAX_FRAMES, BoxDetector

CALIBRATION_S = 2.0
CALIBRATION_MAX_FRAMES = 24
# How far into the video the calibration looks for its first frame that shows a scene: a recording
# may start on black or grey frames (the camera starting, a cut-in).
CALIBRATION_LEAD_S = 10.0


@dataclass(slots=True)
class RunSummary:
    frames: int = 0
    fps: float = 0.0
    estimates: list[IntentEstimate] = field(default_factory=list)
    pushes: int = 0
    detections: int = 0
    interrupted: bool = False
    stopped_early: str = ""
    last_t_ns: int | None = None  # time of the last frame the run ended at (None: none ended)
    arena: ArenaCalibration | None = None
    colors: tuple[str, ...] = ()  # the configured colour classes, the order boxes are counted in
    track_colors: dict[int, str] | None = field(default_factory=dict)  # id -> colour of every track
    # reported (None: the run did not track, e.g. a replay from features)

    def add(self, step: StepOutput) -> None:
        self.estimates += step.estimates
        self.pushes += len(step.finished_pushes)
        if self.track_colors is not None:
            for track in step.tracks:
                self.track_colors[track.track_id] = track.color

    @property
    def box_counts(self) -> dict[str, int] | None:
        """Boxes followed per colour (distinct track ids), the configured colours first; None untracked."""
        if self.track_colors is None:
            return None
        counts = Counter(self.track_colors.values())
        order = [*self.colors, *sorted(set(counts) - set(self.colors))]
        return {name: counts[name] for name in order if counts[name]}


@contextmanager
def deferred_sigint() -> Iterator[Callable[[], bool]]:
    """Yield `stop_requested()`: Ctrl-C only sets a flag the frame loop checks between frames, so
    every output (CSVs, MCAP) stops after the same frame. A second Ctrl-C interrupts at once; any
    later one is ignored, so that it cannot cut short the closing of the files the second one
    started. A program started with Ctrl-C ignored keeps ignoring it."""
    presses = 0

    def handler(signum, frame) -> None:
        nonlocal presses
        presses += 1
        if presses == 2:
            raise KeyboardInterrupt

    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # Started with Ctrl-C ignored (a background job of a script): the Ctrl-C is the script's.
        yield lambda: False
        return
    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: Ctrl-C stays a plain KeyboardInterrupt
        yield lambda: False
        return
    try:
        yield lambda: presses > 0
    finally:
        signal.signal(signal.SIGINT, previous)


# What the finishing step still does after the last frame, as a Ctrl-C there reports it skipped.
SKIPPED_ENDING = "pushes open at the last frame not ended"
SKIPPED_PLOT = "timeline.png not written"
SKIPPED_TABLE = "segment table not printed"
SKIPPED_SCORES = "scores against ground truth not printed"


def say_skipped(skipped: list[str]) -> None:
    """One line on stderr naming what a Ctrl-C during the finishing step left undone."""
    print(f"interrupted while finishing: {', '.join(skipped)}", file=sys.stderr)


def finish_outputs(stages: DownstreamStages, sinks: RunSinks, summary: RunSummary, *, last_t_ns: int | None) -> None:
    """End what is still open at the last frame (`last_t_ns`; None: nothing to end) and close the sinks.

    close() runs even when ending fails (disk full, a second Ctrl-C): the MCAP gets its footer if
    at all possible."""
    summary.last_t_ns = last_t_ns
    try:
        if last_t_ns is not None:
            for step in stages.finish(last_t_ns=last_t_ns):
                sinks.write_step(step)
                summary.add(step)
    except KeyboardInterrupt:
        say_skipped([SKIPPED_ENDING, SKIPPED_PLOT, SKIPPED_TABLE])
        raise
    finally:
        sinks.close()


def lead_in_limit(video_info) -> int:
    """Frames of a blank lead-in read past before a video counts as showing no scene (`CALIBRATION_LEAD_S`)."""
    return int(math.ceil(CALIBRATION_LEAD_S * video_info.fps))


def _first_frames(video_info, limit: int, max_frames: int | None) -> int:
    """How many frames a learner of the first `limit` frames of the scene reads: past a blank lead-in,
    never past the run's own `max_frames`."""
    n = lead_in_limit(video_info) + limit
    return n if max_frames is None else min(n, max(1, max_frames))


# A floor chosen for `--arena-px`: the detector looks for boxes at least 6 px wide in its reduced
# images (`find_box_side_px`); narrower than this even the full frame holds too few pixels of a box.
MIN_BOX_SIDE_PX = 3.0


def calibrate(video_info, *, arena_px, arena_radius_m: float, config: PipelineConfig) -> ArenaCalibration:
    from tracking.arena import NO_ARENA_HINT, arena_from_override, calibrate_arena, is_blank_frame

    if arena_px is not None:
        cx, cy, r = arena_px
        # Checked here, before any output exists, rather than at the first frame's detection.
        if cx + r < 4 or cy + r < 4 or cx - r > video_info.width - 4 or cy - r > video_info.height - 4:
            raise BoxIntentError(
                f"--arena-px circle ({cx}, {cy}, r={r}) lies outside the video's "
                f"{video_info.width}x{video_info.height} frames"
            )
        if cx - r < -2 or cy - r < -2 or cx + r > video_info.width + 2 or cy + r > video_info.height + 2:
            warnings.warn(
                f"--arena-px circle ({cx}, {cy}, r={r}) reaches beyond the {video_info.width}x{video_info.height} "
                "frames; the arena should be fully in view (boxes outside the frame cannot be seen)",
                stacklevel=2,
            )
        widest_d = config.detection.box_side_max_d
        if widest_d * 2 * r < MIN_BOX_SIDE_PX:
            raise BoxIntentError(
                f"--arena-px radius R={r} px is too small: boxes of up to {widest_d:.0%} of the arena's "
                f"diameter would be under {MIN_BOX_SIDE_PX:g} px wide, so R must be at least "
                f"{math.ceil(MIN_BOX_SIDE_PX / (2 * widest_d))} px (R is the floor edge's radius; an arena in "
                f"view usually has R = 0.3-0.5 of the frame height, "
                f"{0.3 * video_info.height:.0f}-{0.5 * video_info.height:.0f} px here)"
            )
        return arena_from_override(cx, cy, r, radius_m=arena_radius_m)
    n = max(1, min(CALIBRATION_MAX_FRAMES, int(CALIBRATION_S * video_info.fps)))
    step = max(1, int(CALIBRATION_S * video_info.fps) // n)
    lead = lead_in_limit(video_info)
    frames: list[np.ndarray] = []
    start = None  # the first frame that shows a scene; the frames looked at are spread from there
    looked = 0
    for i, f in enumerate(read_frames(video_info, max_frames=lead + n * step, quiet=True)):
        looked = i + 1
        if start is None:
            if i >= lead:
                break
            if is_blank_frame(f.image_bgr):
                continue
            start = i
        elif (i - start) % step or is_blank_frame(f.image_bgr):
            continue
        frames.append(f.image_bgr)
        if len(frames) == n:
            break
    if not frames:
        raise InputError(
            f"no arena circle found: the video's first {looked} frame{'s' if looked != 1 else ''} "
            f"({looked / video_info.fps:.1f} s) are blank, uniform with no scene; {NO_ARENA_HINT}"
        )
    return calibrate_arena(frames, radius_m=arena_radius_m, params=config.arena)


# Box sides, as fractions of the floor diameter, that the second look for boxes of an unexpected
# size covers: from a few pixels at 320x240 to boxes only a handful of which fit on a line.
WIDE_BOX_SIDE_D = (0.02, 0.2)
# The largest box side a user may give (tracking.box_side_m), in arena radii: half the radius, a
# quarter of the floor's diameter, where four boxes fill a line across the floor. Twice the widest
# side the second look searches; a larger one is a unit slip (centimetres for metres), not a box.
MAX_BOX_SIDE_R = 0.5


def check_box_side(side_m: float, arena_radius_m: float) -> None:
    """ConfigError unless a given box side (tracking.box_side_m) fits the arena: at most
    MAX_BOX_SIDE_R arena radii."""
    limit_m = MAX_BOX_SIDE_R * arena_radius_m
    if side_m > limit_m:
        raise ConfigError(
            f"tracking.box_side_m = {side_m:g} m is too large for an arena of radius {arena_radius_m:g} m: "
            f"a box side is at most {MAX_BOX_SIDE_R:g} arena radii ({limit_m:g} m)"
        )
# The most boxes of one colour a side may imply for it to explain a frame: above the 2-5 a scene holds,
# far below what a side taken from a scrap implies (every box split into tens).
MAX_BOXES_PER_COLOR = 8
# The most boxes of one colour a scene is expected to hold. A side that makes a frame's every blob a
# 2x2 block of twice as many boxes as that still explains the frame; when the larger side explains it
# with no more than this, that side is the likelier: boxes of about twice the prior's side, not every
# box of the first frame in a 2x2 block.
EXPECTED_MAX_BOXES_PER_COLOR = 5
# Boxes of one side joined face to face make a square only as a 1x1, 2x2 or 3x3 block.
_SQUARE_BLOCKS = (1, 4, 9)


def measure_box_side_m(
    video_info, arena: ArenaCalibration, config: PipelineConfig, *, max_frames: int | None = None
) -> float | None:
    """The boxes' side in metres, as the detector learns it over the video's first frames (None if it
    does not within `learn_max_frames`; usually the first frame is enough). Like the arena circle, a
    calibration of the scene made before the run, so every observation uses the same grouping
    threshold. A detector of its own, so the run's detector is untouched; with the configured prior
    it learns from the same frames in the same order, hence the same value. `max_frames`: the run's
    own limit, not read past. See `scene_detector` for boxes outside the configured side range."""
    return _measured_side(video_info, arena, config, max_frames=max_frames)[0]


def _measured_side(
    video_info, arena: ArenaCalibration, config: PipelineConfig, *, max_frames: int | None,
    grouping_warning: bool = True,
) -> tuple[float | None, bool]:
    """(box side in metres or None, whether it came from the second look: boxes the configured prior
    cannot account for, which the run's detector must then be sized for).

    Boxes outside the configured side range (`detection.box_side_min_d` .. `box_side_max_d`) are never
    learned there. When nothing is learned, the video gets a second look, below and then above that
    range within `WIDE_BOX_SIDE_D`; a side found there is taken if it explains the blobs of that look's
    first frame better than the prior (`_side_beats_prior`). A prior that explains them is kept: a
    frame of 2x2 blocks of boxes, or of boxes in pairs, holds no whole box to learn from, and the
    prior splits it right."""
    if config.tracking.box_side_m is not None:  # the user's own measurement
        side_m = float(config.tracking.box_side_m)
        check_box_side(side_m, arena.radius_m)
        own = BoxDetector(config.detection, arena)
        return side_m, not own.learns_side_px(side_m / arena.m_per_px)
    limit = max(1, config.detection.learn_max_frames)
    if max_frames is not None:
        limit = max(1, min(limit, max_frames))
    d = config.detection
    side_m, seen, _, prior_px = _learned_side_m(video_info, arena, d, limit, max_frames)
    second = False
    min_area = d.min_visible_area
    if side_m is None:
        # Below the prior, then above it: one range each, as a detector drops blobs smaller than a share
        # of its prior's area before it learns, and a range spanning both would drop the smallest boxes.
        for lo, hi in ((WIDE_BOX_SIDE_D[0], d.box_side_min_d), (d.box_side_max_d, WIDE_BOX_SIDE_D[1])):
            if lo >= hi:
                continue
            wide = replace(d, box_side_min_d=lo, box_side_max_d=hi)
            # Judged on that look's own census: the blobs the prior drops as scraps are the small boxes.
            found_m, _, census, _ = _learned_side_m(video_info, arena, wide, limit, max_frames)
            if found_m is not None and _side_beats_prior(census, found_m / arena.m_per_px, prior_px, min_area):
                side_m, second = found_m, True
                warnings.warn(
                    f"{video_info.path}: the boxes' side, {side_m:.3f} m, is {side_m / (2 * arena.radius_m):.1%} "
                    f"of the floor diameter, outside detection.box_side_min_d .. box_side_max_d "
                    f"({d.box_side_min_d:g} .. {d.box_side_max_d:g}); boxes are detected at the side measured "
                    "(if the boxes are not that size, check the arena circle, e.g. with --arena-px)",
                    stacklevel=3,
                )
                break
    if side_m is None and grouping_warning and config.features.eps_group_sides > 0:
        # No frame of the scene read: every frame looked at was blank (a lead-in past the frames read).
        where = (f"in the first {seen} frame{'s' if seen != 1 else ''} (no box looked whole)" if seen
                 else "(every frame read before it gave up was blank)")
        warnings.warn(
            f"the box side was not learned {where}; the grouping threshold falls back to features.eps_group_r = "
            f"{config.features.eps_group_r} arena radii (set tracking.box_side_m to give the side)",
            stacklevel=3,
        )
    return side_m, second


def _learned_side_m(
    video_info, arena: ArenaCalibration, params, limit: int, max_frames: int | None
) -> tuple[float | None, int, list[tuple[str, float, bool]], float]:
    """What a detector with `params` learns in the scene's first `limit` frames: (side in metres or None,
    frames of the scene read, the blob census of the first frame holding a blob, the detector's prior
    side in pixels)."""
    probe = BoxDetector(params, arena)
    seen = 0
    census: list[tuple[str, float, bool]] = []
    # Frames of a blank lead-in are read past (the run's detector skips them too) and not counted.
    for vf in read_frames(video_info, max_frames=_first_frames(video_info, limit, max_frames), quiet=True):
        if not census:
            census = probe.blob_census(vf.image_bgr)
        probe.detect(vf.image_bgr, frame=vf.index, t_ns=vf.t_ns)
        if not probe.scene_started:
            continue
        seen += 1
        if probe.single_box_area_px_ is not None:
            return math.sqrt(probe.single_box_area_px_) * arena.m_per_px, seen, census, probe.prior_side_px
        if seen >= limit:
            break
    return None, seen, census, probe.prior_side_px


def _boxes_per_color(
    census: list[tuple[str, float, bool]], side_px: float, min_visible_area: float
) -> dict[str, int] | None:
    """How many boxes of `side_px` each colour's blobs (colour, area px, looks square) hold, as the
    detector would count them (round(area / box area), blobs under `min_visible_area` of a box
    dropped); None when a square blob would hold no square block of boxes."""
    box_area = side_px * side_px
    counts: dict[str, int] = {}
    for color, area, square in census:
        ratio = area / box_area
        if ratio < min_visible_area:
            continue
        n = max(1, int(ratio + 0.5))
        if square and n not in _SQUARE_BLOCKS:
            return None
        counts[color] = counts.get(color, 0) + n
    return counts


def _explains(counts: dict[str, int] | None) -> bool:
    """Whether boxes counted by `_boxes_per_color` account for a frame's blobs: every square blob holds
    a square block of boxes, no colour more than MAX_BOXES_PER_COLOR boxes, and some colour at least
    two (a scene has 2-5 of each: a side that makes one box of each colour's blob is the side of a
    block of boxes, as after to-groups)."""
    return bool(counts) and 2 <= max(counts.values()) <= MAX_BOXES_PER_COLOR


def _side_beats_prior(
    census: list[tuple[str, float, bool]], side_px: float, prior_px: float, min_visible_area: float
) -> bool:
    """Whether a side found by the second look, not the prior, accounts for the first frame's blobs:
    it explains them and the prior does not, or the prior needs more than EXPECTED_MAX_BOXES_PER_COLOR
    boxes of some colour where the side needs no more than that of any."""
    found = _boxes_per_color(census, side_px, min_visible_area)
    if not _explains(found):
        return False
    prior = _boxes_per_color(census, prior_px, min_visible_area)
    if not _explains(prior):
        return True
    return max(found.values()) <= EXPECTED_MAX_BOXES_PER_COLOR < max(prior.values())


def scene_detector(
    video_info, arena: ArenaCalibration, config: PipelineConfig, *, max_frames: int | None = None,
    grouping_warning: bool = True,
) -> tuple[BoxDetector, float | None]:
    """The run's box detector and the box side (m, None when unknown) measured before the run.

    The detector keeps the configured side prior unless the side comes from the second look
    (`_measured_side`) or is given as `tracking.box_side_m` outside the prior's learning window:
    then it is sized from that side, as with the prior such boxes would be dropped as scraps or
    split into several. `grouping_warning`: say when no side was found and the intent features'
    grouping threshold falls back (off for runs without features). The detector has measured the
    floor's colour (`floor_bgr_`, `balance_gains_`) on the video's first frame lit enough, as the
    probes do, unless there is none in the first `BALANCE_MAX_FRAMES`."""
    side_m, sized = _measured_side(
        video_info, arena, config, max_frames=max_frames, grouping_warning=grouping_warning
    )
    detector = BoxDetector(config.detection, arena, box_side_m=side_m if sized else None)
    # The floor's colour is measured now, on the frame a probe would take it from, so that the run
    # can say (and log) before its first frame whether it balances a tinted light.
    if config.detection.white_balance:
        limit = BALANCE_MAX_FRAMES if max_frames is None else max(1, min(BALANCE_MAX_FRAMES, max_frames))
        looked = 0
        for vf in read_frames(video_info, max_frames=_first_frames(video_info, limit, max_frames), quiet=True):
            # As the detector's own wait for a lit floor, counted from the end of a blank lead-in.
            looked += detector.learn_floor(vf.image_bgr)
            if detector.floor_bgr_ is not None or looked >= limit:
                break
    return detector, side_m


def process_video(
    video: Path,
    *,
    out_dir: Path,
    config: PipelineConfig | None = None,
    config_path: Path | None = None,
    model_path: Path | None = None,
    arena_px: tuple[int, int, int] | None = None,
    arena_radius_m: float = 1.5,
    force: bool = False,
    write_mcap: bool = True,
    log_images_every: int | None = None,
    log_views_every: int | None = None,
    rerun_spawn: bool = False,
    rrd_path: Path | None = None,
    truth_path: Path | None = None,
    progress: bool = True,
    max_frames: int | None = None,
) -> RunSummary:
    """Process `video` into `out_dir` (tracks.csv, pushes.csv, timeline.csv, run.mcap, timeline.png)."""
    if not 0.3 <= arena_radius_m <= 20.0:
        raise BoxIntentError(f"--arena-radius-m must be in [0.3, 20] metres, got {arena_radius_m}")
    if max_frames is not None and max_frames < 1:
        raise BoxIntentError(f"--max-frames must be >= 1, got {max_frames}")
    if log_images_every is not None and log_images_every < 0:
        raise BoxIntentError(f"--log-images must be >= 0, got {log_images_every}")
    if log_views_every is not None and log_views_every < 1:
        raise BoxIntentError(f"--log-views must be >= 1, got {log_views_every}")
    if rerun_spawn and rrd_path is not None:
        raise BoxIntentError("--rerun and --rrd exclude each other: stream live or save a recording")
    # The views are drawn into the MCAP log only; images go to a rerun recording too.
    if not write_mcap and log_views_every is not None:
        warnings.warn("--log-views ignored: nothing logs it with --no-mcap", stacklevel=2)
    if not write_mcap and log_images_every is not None and not rerun_spawn and rrd_path is None:
        warnings.warn(
            "--log-images ignored: nothing logs it with --no-mcap and neither --rrd nor --rerun", stacklevel=2
        )
    if rerun_spawn:
        from pipeline.rerun_viewer import live_viewer_problem

        problem = live_viewer_problem()
        if problem:
            raise BoxIntentError(problem)
    config = config if config is not None else load_config(config_path)
    info = probe_video(Path(video))
    truth = _load_truth(truth_path, info)
    if truth is not None:
        warn_if_other_arena_radius(truth, arena_radius_m, truth_path)
    model = load_model(model_path, config)
    made = not Path(out_dir).exists()
    inputs = (Path(video), truth_path, model_path, config_path)
    # The run's own files, whichever it writes this time: --rrd must not name one, and an earlier run's
    # are replaced (a run log left beside CSVs of a run with --no-mcap would not be theirs); run.rrd is
    # where --rrd says and checked there.
    run_files = run_writes(write_mcap=True)
    if rrd_path is not None:
        if any(Path(rrd_path).absolute() == (Path(out_dir) / name).absolute() for name in run_files):
            raise BoxIntentError(f"--rrd {rrd_path}: is one of the run's own outputs; name it e.g. run.rrd")
        prepare_out_file(rrd_path, force=force, inputs=inputs, flag="--rrd")
    had_results = any((Path(out_dir) / name).exists() for name in run_files)
    out_dir = prepare_out_dir(
        out_dir,
        force=force,
        inputs=inputs,
        writes=run_writes(write_mcap=write_mcap),
    )
    # A calibration that fails has written nothing: the folder made for this run goes with it.
    with removed_if_left_empty(out_dir, made=made):
        if rerun_spawn:
            from pipeline.rerun_viewer import ensure_viewer

            # Before any output is written: a viewer that cannot start leaves nothing behind.
            ensure_viewer()
        try:
            arena = calibrate(info, arena_px=arena_px, arena_radius_m=arena_radius_m, config=config)
            detector, box_side_m = scene_detector(info, arena, config, max_frames=max_frames)
        except KeyboardInterrupt:
            # Ctrl-C in the first seconds, before the outputs open (they log the calibration): a run
            # stopped before its first frame keeps the CSV headers, as any stopped run keeps its CSVs;
            # in a folder of an earlier run it has written nothing, and the earlier run stays whole
            # (a Ctrl-C that soon is often "wrong folder").
            if not had_results:
                write_headers(out_dir)
            raise
    if progress:
        side_given = config.tracking.box_side_m is not None
        print(format_scene(arena, given=arena_px is not None, box_side_m=box_side_m, side_given=side_given,
                           balance_gains=detector.balance_gains_,
                           max_balance_gain=config.detection.max_balance_gain), file=sys.stderr)
    stages = DownstreamStages(
        config, arena_radius_m=arena_radius_m, model=model, m_per_px=arena.m_per_px, box_side_m=box_side_m
    )
    per_observation = views_every_for(info.fps, config.features.rate_hz)
    if log_images_every is None:
        log_images_every = per_observation
    if log_views_every is None:
        # Annotations are drawn on the logged images; with images off, once per observation.
        log_views_every = log_images_every or per_observation
    summary = RunSummary(fps=info.fps, arena=arena, colors=tuple(c.name for c in config.detection.colors))
    clear_earlier_results(out_dir, run_files, inputs=inputs)
    sinks = RunSinks(
        out_dir,
        write_mcap=write_mcap,
        log_images_every=log_images_every,
        views_every_frames=log_views_every,
        rerun_spawn=rerun_spawn,
        rrd_path=rrd_path,
        run_info={
            "command": "process",
            "video": str(video),
            "arena_radius_m": arena_radius_m,
            "fps": info.fps,
            "box_side_m": box_side_m,
            "floor_bgr": detector.floor_bgr_,
            "balance_gains_bgr": detector.balance_gains_,
        },
        config=config.to_dict(),
        model_info=model_identity(model, model_path),
        arena=arena,
        feature_names=list(stages.features.names),
    )
    bar = _progress(info, progress, max_frames)
    last_t_ns = 0
    # The report is part of the deferred region: a single Ctrl-C there lets the table and the plot finish.
    with deferred_sigint() as stop_requested:
        try:
            for vf in read_frames(info, max_frames=max_frames):
                detections = detector.detect(vf.image_bgr, frame=vf.index, t_ns=vf.t_ns)
                summary.detections += len(detections)
                sinks.write_frame(vf, detections)
                for step in stages.on_detections(detections, frame=vf.index, t_ns=vf.t_ns):
                    sinks.write_step(step)
                    summary.add(step)
                detector.box_counts = stages.tracker.counts_per_color
                summary.frames = vf.index + 1
                last_t_ns = vf.t_ns
                if bar is not None:
                    bar.update(1)
                if stop_requested():
                    summary.interrupted = True
                    break
        except KeyboardInterrupt:
            summary.interrupted = True
        except VideoFrameSizeChanged as exc:
            summary.stopped_early = str(exc)
        finally:
            if bar is not None:
                bar.close()
            finish_outputs(stages, sinks, summary, last_t_ns=last_t_ns if summary.frames else None)
        if summary.frames and not summary.detections:
            names = ", ".join(c.name for c in config.detection.colors)
            warnings.warn(
                f"no boxes were detected in {summary.frames} frames (colours looked for: {names}); "
                "outputs hold no tracks or pushes. Check the [detection] colour classes and --arena-px",
                stacklevel=2,
            )
        report_run(summary, out_dir, truth)
    if summary.stopped_early:
        raise BoxIntentError(summary.stopped_early + f"; outputs cover frames 0..{summary.frames - 1}")
    return summary


def _progress(info, enabled: bool, max_frames: int | None):
    if not enabled:
        return None
    from tqdm import tqdm

    total = info.frame_count or None
    if max_frames is not None:
        total = min(total or max_frames, max_frames)
    return tqdm(total=total, unit="frame", desc="process", file=sys.stderr, dynamic_ncols=True)


def _load_truth(truth_path: Path | None, info=None):
    """The ground truth, with a warning when it cannot be this video's (another rate or length)."""
    if truth_path is None:
        return None
    from recordings.truth import load_truth

    truth = load_truth(Path(truth_path))
    if info is not None:
        warn_if_another_videos_truth(truth, info, truth_path)
    return truth


def warn_if_other_arena_radius(truth, arena_radius_m: float, truth_path: Path) -> None:
    """A warning when the truth's arena radius is not the run's: every world distance of the run (tracks,
    pushes, the box side) is then off by their ratio, and the push and intent thresholds with it."""
    truth_r = truth.arena_radius_m
    if truth_r and abs(truth_r - arena_radius_m) > 0.01 * truth_r:
        warnings.warn(
            f"{truth_path} gives an arena radius of {truth_r:g} m, this run uses {arena_radius_m:g} m "
            f"(--arena-radius-m, default 1.5): its world distances are off by {arena_radius_m / truth_r:.2f}x; "
            f"pass --arena-radius-m {truth_r:g}",
            stacklevel=3,
        )


def warn_if_another_videos_truth(truth, info, truth_path: Path) -> None:
    """A warning when `truth` cannot be the video `info` describes: another rate, length or frame size."""
    video_s = info.frame_count / info.fps if info.frame_count else None
    truth_s = truth.n_frames / truth.rate_hz if truth.rate_hz else None
    other_rate = truth.rate_hz and abs(truth.rate_hz - info.fps) > 0.01 * info.fps
    other_length = video_s and truth_s and abs(video_s - truth_s) > max(1.0, 0.02 * video_s)
    rendered = truth.video
    other_size = rendered is not None and (rendered.width, rendered.height) != (info.width, info.height)
    if other_rate or other_length or other_size:
        size = f", {rendered.width}x{rendered.height}" if rendered is not None else ""
        warnings.warn(
            f"{truth_path} looks like another video's truth ({truth.rate_hz:g} Hz, {truth_s or 0:.1f} s{size}; "
            f"the video: {info.fps:g} fps, {f'{video_s:.1f} s, ' if video_s else ''}{info.width}x{info.height}): "
            "scores against it may mean nothing",
            stacklevel=3,
        )


def report_run(summary: RunSummary, out_dir: Path, truth) -> None:
    """Print the segment table (and scores against truth) and write timeline.png."""
    estimates = summary.estimates
    if summary.interrupted:
        print(
            f"interrupted after {summary.frames} frames ({summary.frames / max(summary.fps, 1e-9):.1f} s of video); "
            f"outputs in {out_dir} are complete up to there",
            file=sys.stderr,
        )
    counts = summary.box_counts

    def print_counts() -> None:
        if counts is not None:
            print(format_box_counts(counts, summary.pushes))

    def print_table() -> None:
        print_counts()
        print(format_segments(label_segments(estimates, end_ns=summary.last_t_ns)))

    if not estimates:
        print_counts()
        warnings.warn("no observations were made (video too short?)", stacklevel=2)
        return
    truth_t = truth_y = None
    if truth is not None:
        truth_t, truth_y = truth.t_s, truth.labels()
    # The file first: a printout that fails (Ctrl-C, a reader that has gone: `| head`) leaves it written.
    steps = [
        (SKIPPED_PLOT, lambda: plot_timeline(estimates, out_dir / "timeline.png", truth_t_s=truth_t,
                                             truth_labels=truth_y)),
        (SKIPPED_TABLE, print_table),
    ]
    if truth is not None:
        steps.append((SKIPPED_SCORES, lambda: _print_truth_scores(estimates, truth)))
    for i, (_, step) in enumerate(steps):
        try:
            step()
        except KeyboardInterrupt:
            say_skipped([skipped for skipped, _ in steps[i:]])
            raise


def _print_truth_scores(estimates: list[IntentEstimate], truth) -> None:
    from models.dataset import labels_at
    from models.metrics import summarize
    from pipeline.records import LABELS

    t_s = np.array([e.t_ns / NS_PER_S for e in estimates])
    y_true = labels_at(truth, t_s)
    y_pred = np.array([LABELS.index(e.label) for e in estimates])
    rate_hz = 1.0 / float(t_s[1] - t_s[0]) if len(t_s) > 1 else 2.0
    first_move = np.searchsorted(t_s, [g.t_first_move_s - 1e-9 for g in truth.goal_segments])
    starts = np.searchsorted(t_s, [g.t_start_s - 1e-9 for g in truth.goal_segments])
    bounds = [(int(a), int(b)) for a, b in zip(starts, [*starts[1:], len(t_s)], strict=True) if b > a]
    kept = [i for i, (a, b) in enumerate(zip(starts, [*starts[1:], len(t_s)], strict=True)) if b > a]
    stats = summarize(
        y_true, y_pred, rate_hz=rate_hz, segment_bounds=bounds, first_move_index=[int(first_move[i]) for i in kept]
    )
    line = f"against ground truth: on-line accuracy {stats['accuracy']:.3f}"
    if stats.get("mean_ttcc_obs") is not None:
        line += (
            f", mean TTCC {stats['mean_ttcc_obs']:.1f} observations ({stats['mean_ttcc_s']:.1f} s) over "
            f"{stats['n_segments']} goal{'' if stats['n_segments'] == 1 else 's'} "
            f"({stats['n_never_correct']} never correct; "
            f"earliest-evidence bound {stats.get('mean_bound_obs') or 0:.1f} observations)"
        )
    print(line)
