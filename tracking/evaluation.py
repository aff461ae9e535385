"""Scoring perception against synthetic ground truth with the field's peer metrics.

Box tracking: CLEAR-MOT (MOTA), IDF1 and identity switches from py-motmetrics, and the mean
position error of matched tracks in metres. Push events: precision, recall and F1, where a
detected push matches a true push of the same box (the box its track followed most) when
its end time is within `push_match_s` and its end position within one box side.

True pushes that move their box less than `MIN_SCORED_PUSH_M` are "don't care": the push
detector's specification calls such displacements jitter (`PushParams.min_push_dist_m`, whose
default this is), so they are neither required for recall nor, when a detection matches one,
counted against precision. The threshold is fixed, not the detector's current setting, so that
raising `min_push_dist_m` cannot excuse misses. Their number is reported beside the scores.
"""

from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.records import NS_PER_S, PushEvent, Track
from recordings.truth import SceneTruth, load_truth
from tracking.push_detection import PushParams

PUSH_MATCH_S = 1.5
MIN_SCORED_PUSH_M = PushParams().min_push_dist_m


@dataclass(frozen=True, slots=True)
class TrackingScores:
    scene: str
    frames: int
    mota: float
    idf1: float
    id_switches: int
    mean_pos_err_m: float
    mean_pos_err_r: float
    push_precision: float
    push_recall: float
    push_f1: float
    true_pushes: int  # scored (at least MIN_SCORED_PUSH_M long)
    detected_pushes: int  # not matched to a short true push
    short_true_pushes: int  # don't care


@dataclass(frozen=True, slots=True)
class PushMatch:
    """Counts of one scene's push matching (see the module notes on short true pushes)."""

    matched: int  # detected pushes matched to scored true pushes
    detected: int  # detected pushes, less those matched to short true pushes
    true: int  # scored true pushes
    short_true: int  # true pushes shorter than MIN_SCORED_PUSH_M

    def scores(self) -> tuple[float, float, float]:
        """(precision, recall, F1)."""
        precision = self.matched / self.detected if self.detected else (1.0 if not self.true else 0.0)
        recall = self.matched / self.true if self.true else 1.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        return precision, recall, f1


def score_tracks(
    truth: SceneTruth, tracks_by_frame: list[list[Track]], pushes: list[PushEvent], *, scene: str = ""
) -> TrackingScores:
    """Score per-frame tracks (index k <-> truth frame k) and push events against `truth`."""
    import motmetrics as mm

    side_m = float(np.mean([b.side_m for b in truth.boxes]))
    acc = mm.MOTAccumulator(auto_id=True)
    gt_ids = [b.id for b in truth.boxes]
    errors: list[float] = []
    pairs: Counter[tuple[int, int]] = Counter()
    n = min(len(tracks_by_frame), truth.n_frames)
    for k in range(n):
        tracks = tracks_by_frame[k]
        gt_xy = truth.box_xy_m[k]
        hyp_xy = np.array([t.xy_m for t in tracks], dtype=float).reshape(-1, 2)
        d = np.linalg.norm(gt_xy[:, None, :] - hyp_xy[None, :, :], axis=2)
        dist = np.where(d <= side_m, d, np.nan)
        acc.update(gt_ids, [t.track_id for t in tracks], dist)
    # The events table is rebuilt on every access: read it once, after the last frame.
    events = acc.mot_events
    matched = events[events.Type.isin(["MATCH", "SWITCH"])]
    for oid, hid, dd in zip(matched.OId, matched.HId, matched.D, strict=True):
        errors.append(float(dd))
        pairs[(int(hid), int(oid))] += 1
    mh = mm.metrics.create()
    summary = mh.compute(acc, metrics=["mota", "idf1", "num_switches"], name="scene")
    match = match_pushes(truth, pushes, majority_box(pairs), side_m=side_m)
    precision, recall, f1 = match.scores()
    mean_err = float(np.mean(errors)) if errors else float("nan")
    return TrackingScores(
        scene=scene,
        frames=n,
        mota=float(summary["mota"].iloc[0]),
        idf1=float(summary["idf1"].iloc[0]),
        id_switches=int(summary["num_switches"].iloc[0]),
        mean_pos_err_m=mean_err,
        mean_pos_err_r=mean_err / truth.arena_radius_m,
        push_precision=precision,
        push_recall=recall,
        push_f1=f1,
        true_pushes=match.true,
        detected_pushes=match.detected,
        short_true_pushes=match.short_true,
    )


def majority_box(pairs: Counter[tuple[int, int]]) -> dict[int, int]:
    """track id -> the box id it was matched to most often."""
    track_to_box: dict[int, int] = {}
    for (hid, oid), _ in sorted(pairs.items(), key=lambda kv: (-kv[1], kv[0])):
        track_to_box.setdefault(hid, oid)
    return track_to_box


def track_to_box_map(truth: SceneTruth, tracks_by_frame: list[list[Track]]) -> dict[int, int]:
    """Which true box each track followed most: nearest box within one side, per frame."""
    side_m = float(np.mean([b.side_m for b in truth.boxes]))
    pairs: Counter[tuple[int, int]] = Counter()
    for k in range(min(len(tracks_by_frame), truth.n_frames)):
        for t in tracks_by_frame[k]:
            d = np.linalg.norm(truth.box_xy_m[k] - np.asarray(t.xy_m), axis=1)
            j = int(np.argmin(d))
            if d[j] <= side_m:
                pairs[(t.track_id, truth.boxes[j].id)] += 1
    return majority_box(pairs)


def score_pushes(
    truth: SceneTruth, pushes: list[PushEvent], track_to_box: dict[int, int], *, side_m: float
) -> tuple[float, float, float]:
    """(precision, recall, F1) of `match_pushes`."""
    return match_pushes(truth, pushes, track_to_box, side_m=side_m).scores()


def match_pushes(
    truth: SceneTruth, pushes: list[PushEvent], track_to_box: dict[int, int], *, side_m: float
) -> PushMatch:
    """Greedy one-to-one matching by end-time difference, against every true push; matches with
    short true pushes are then set aside (don't care)."""
    candidates = []
    for i, p in enumerate(pushes):
        box = track_to_box.get(p.track_id)
        for j, q in enumerate(truth.pushes):
            if q.box_id != box:
                continue
            dt = abs(p.t_end_ns / NS_PER_S - q.t_end_s)
            dxy = float(np.hypot(p.end_xy_m[0] - q.end_xy_m[0], p.end_xy_m[1] - q.end_xy_m[1]))
            if dt <= PUSH_MATCH_S and dxy <= side_m:
                candidates.append((dt, i, j))
    short = {j for j, q in enumerate(truth.pushes) if _push_length_m(q) < MIN_SCORED_PUSH_M}
    used_p: set[int] = set()
    used_q: set[int] = set()
    matched = to_short = 0
    for _, i, j in sorted(candidates):
        if i not in used_p and j not in used_q:
            used_p.add(i)
            used_q.add(j)
            if j in short:
                to_short += 1
            else:
                matched += 1
    return PushMatch(matched=matched, detected=len(pushes) - to_short, true=len(truth.pushes) - len(short),
                     short_true=len(short))


def _push_length_m(q) -> float:
    return float(np.hypot(q.end_xy_m[0] - q.start_xy_m[0], q.end_xy_m[1] - q.start_xy_m[1]))


def scene_video(scene_dir: Path, truth: SceneTruth | None = None) -> Path:
    """The scene folder's video: the file its truth names (`video.file`) when that is in the folder,
    else scene.mp4 or scene.avi (what `boxintent synth` writes)."""
    named = truth.video.file if truth is not None and truth.video is not None else None
    candidates = ([named] if named else []) + ["scene.mp4", "scene.avi"]
    for name in candidates:
        if (Path(scene_dir) / name).is_file():
            return Path(scene_dir) / name
    looked = " or ".join(dict.fromkeys(candidates))
    raise InputError(f"{scene_dir}: no {looked} (make a scene with `boxintent synth`)")


def checked_scene_files(scene_dirs: Sequence[Path], *, truths_must_load: bool) -> list[Path]:
    """Each scene folder's truth.json and video, checked before the first (long) scene runs: every
    folder exists and holds a truth.json, then (what takes longer) its video is found and OpenCV
    decodes a frame of it. With `truths_must_load` each truth must load too; otherwise one that does
    not is left for its scene's run to report, and its video is looked for under the default names."""
    from pipeline.video import probe_video

    for scene_dir in scene_dirs:
        if Path(scene_dir).is_file():
            raise InputError(
                f"{scene_dir}: is a file, not a scene folder (give the folder holding truth.json and the video)"
            )
        if not Path(scene_dir).is_dir():
            raise InputError(f"{scene_dir}: no such scene folder")
        if not (Path(scene_dir) / "truth.json").is_file():
            raise InputError(f"{scene_dir}: no truth.json (make a scene with `boxintent synth`)")
    files: list[Path] = []
    for scene_dir in scene_dirs:
        truth_path = Path(scene_dir) / "truth.json"
        try:
            truth = load_truth(truth_path)
        except InputError:
            if truths_must_load:
                raise
            truth = None
        video = scene_video(scene_dir, truth)
        probe_video(video)
        files += [truth_path, video]
    return files


def scene_steps(
    scene_dir: Path, *, config, progress: bool = False, grouping_warning: bool = True
) -> tuple[SceneTruth, Iterator]:
    """A rendered scene folder's truth, and the pipeline's steps (`StepOutput`) over its video as
    `boxintent process` makes them: arena calibration, the detector sized by `scene_detector`,
    tracking, push detection and features; the end-of-stream steps last. The video is the one the
    truth names when it is in the folder, else scene.mp4 or scene.avi. `grouping_warning`: off when
    the features are not used (see `scene_detector`)."""
    from pipeline.downstream import DownstreamStages
    from pipeline.process import calibrate, scene_detector, warn_if_another_videos_truth
    from pipeline.video import probe_video, read_frames
    from tracking.arena import NO_ARENA_HINT

    truth_path = Path(scene_dir) / "truth.json"
    truth = load_truth(truth_path)
    info = probe_video(scene_video(scene_dir, truth))
    warn_if_another_videos_truth(truth, info, truth_path)
    try:
        arena = calibrate(info, arena_px=None, arena_radius_m=truth.arena_radius_m, config=config)
    except InputError as exc:
        # Scenes are scored on the circle found in their video: there is no --arena-px to suggest here.
        reason = str(exc).removesuffix(f"; {NO_ARENA_HINT}")
        raise InputError(f"{scene_dir}: {reason} (a scene's video must show its arena in its first seconds)") from None
    detector, box_side_m = scene_detector(info, arena, config, grouping_warning=grouping_warning)
    stages = DownstreamStages(
        config, arena_radius_m=truth.arena_radius_m, m_per_px=arena.m_per_px, box_side_m=box_side_m
    )

    def steps() -> Iterator:
        frames = read_frames(info)
        if progress:
            from tqdm import tqdm

            frames = tqdm(frames, total=info.frame_count or None, unit="frame", desc=Path(scene_dir).name,
                          file=sys.stderr)
        last_t_ns = 0
        for vf in frames:
            detections = detector.detect(vf.image_bgr, frame=vf.index, t_ns=vf.t_ns)
            yield from stages.on_detections(detections, frame=vf.index, t_ns=vf.t_ns)
            detector.box_counts = stages.tracker.counts_per_color
            last_t_ns = vf.t_ns
        yield from stages.finish(last_t_ns=last_t_ns)

    return truth, steps()


def perceive_scene(scene_dir: Path, *, config, progress: bool = False) -> tuple[SceneTruth, list[list[Track]], list]:
    """Run calibration, detection, tracking and push detection on a rendered scene's video."""
    # Tracks and pushes are scored here, not the features that use the box side.
    truth, steps = scene_steps(scene_dir, config=config, progress=progress, grouping_warning=False)
    tracks_by_frame: list[list[Track]] = []
    pushes: list[PushEvent] = []
    _collect(steps, tracks_by_frame, pushes)
    return truth, tracks_by_frame, pushes


def _collect(steps, tracks_by_frame: list[list[Track]], pushes: list[PushEvent]) -> None:
    for step in steps:
        if step.frame >= 0:
            assert step.frame == len(tracks_by_frame), "frames must arrive in order"
            tracks_by_frame.append(step.tracks)
        pushes += step.finished_pushes


def eval_tracking(
    scene_dirs: list[Path],
    *,
    config,
    out_csv: Path | None = None,
    force: bool = False,
    inputs: tuple = (),
    progress: bool = True,
) -> list[TrackingScores]:
    """Score each scene; the table (and `out_csv`) keeps the scenes scored before a failure or Ctrl-C.
    `out_csv` may be none of the scenes' files nor of `inputs` (e.g. the config file)."""
    from pipeline.outputs import prepare_out_file

    # Every input and the output are checked before the first (long) scene runs. A truth that does not
    # load is reported when its scene is scored, after the checks of the outputs.
    read = [*inputs, *checked_scene_files(scene_dirs, truths_must_load=False)]
    if out_csv is not None:
        prepare_out_file(out_csv, force=force, inputs=tuple(read), flag="--out-csv")
    rows: list[TrackingScores] = []
    try:
        for scene_dir in scene_dirs:
            truth, tracks, pushes = perceive_scene(scene_dir, config=config, progress=progress)
            rows.append(score_tracks(truth, tracks, pushes, scene=str(scene_dir)))
    finally:
        if rows:
            # The file first: a printout that fails (a reader that has gone: `| head`) leaves it written.
            if out_csv is not None:
                _write_scores_csv(rows, Path(out_csv))
            if len(rows) < len(scene_dirs):
                print(f"scored {len(rows)} of {len(scene_dirs)} scenes before stopping:", file=sys.stderr)
            print(format_scores(rows))
    return rows


def _write_scores_csv(rows: list[TrackingScores], path: Path) -> None:
    import csv

    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(asdict(rows[0]).keys()))
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)


def format_scores(rows: list[TrackingScores]) -> str:
    """The scores as a table, a row per scene named as in the CSV (the folder as given), then the
    mean over scenes and the total of frames."""
    head = (f"{'scene':<28} {'frames':>6} {'MOTA':>6} {'IDF1':>6} {'IDsw':>5} {'err_r':>6} {'pushP':>6} "
            f"{'pushR':>6} {'pushF1':>6}")
    lines = [head]
    for r in rows:
        lines.append(
            f"{_scene_label(r.scene):<28} {r.frames:6d} {r.mota:6.3f} {r.idf1:6.3f} {r.id_switches:5d} "
            f"{r.mean_pos_err_r:6.3f} {r.push_precision:6.3f} {r.push_recall:6.3f} {r.push_f1:6.3f}"
        )
    if len(rows) > 1:
        lines.append(
            f"{'mean':<28} {'':>6} {np.mean([r.mota for r in rows]):6.3f} "
            f"{np.mean([r.idf1 for r in rows]):6.3f} {np.mean([r.id_switches for r in rows]):5.2f} "
            f"{np.mean([r.mean_pos_err_r for r in rows]):6.3f} {np.mean([r.push_precision for r in rows]):6.3f} "
            f"{np.mean([r.push_recall for r in rows]):6.3f} {np.mean([r.push_f1 for r in rows]):6.3f}"
        )
        lines.append(f"{len(rows)} scenes, {sum(r.frames for r in rows)} frames")
    return "\n".join(lines)


def _scene_label(scene: str, width: int = 28) -> str:
    """The scene as given, its end kept when it is too long (folders often differ only there)."""
    return scene if len(scene) <= width else "…" + scene[-(width - 1):]
