"""`boxintent tune-push`: search the push-detection hysteresis by replaying logged tracks.

Push detection only reads tracks, so each candidate parameter set replays the logged
`/tracks` (kept in memory after one read) through a fresh `PushDetector`: hundreds of
candidates cost seconds, not re-runs of the video. Candidates are scored by push F1 against
ground truth; the best few are also run through features and the CRF for on-line accuracy and
TTCC when the truth has goal labels.

Ground truth per log: a `truth.json` from `boxintent synth`, or a CSV of hand-labelled push
ends with header `t_end_s` and optional `x_end_m,y_end_m` (one row per push; a detected push
matches when its end is within 1.5 s, and within 0.15 arena radii when positions are given).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
import re
import sys
import warnings
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig, config_from_dict, section_to_toml
from pipeline.errors import ConfigError, InputError, refuse_special_file
from pipeline.outputs import prepare_out_dir, removed_if_left_empty
from pipeline.parallel import check_jobs, ordered_map
from pipeline.records import NS_PER_S, PushEvent, Track

TUNE_FILES = ("tune_push.csv", "push.toml", "tune_push.png")
HAND_LABEL_POS_TOL_R = 0.15
PUSH_MATCH_S = 1.5
SEARCH_FACTOR = 2.5  # candidates span [default / f, default * f], log-uniform


@dataclass(frozen=True, slots=True)
class HandPush:
    t_end_s: float
    end_xy_m: tuple[float, float] | None


@dataclass(slots=True)
class TuneScene:
    name: str
    tracks_by_frame: list[list[Track]]
    truth: object | None  # SceneTruth
    hand_pushes: list[HandPush] | None
    track_to_box: dict[int, int]
    arena_radius_m: float
    m_per_px: float | None = None  # the camera view's scale, from the log's calibration
    box_side_m: float | None = None  # the boxes' side measured by the logged run (None in older logs)


@dataclass(frozen=True, slots=True)
class Candidate:
    params: object  # PushParams
    f1: float
    precision: float
    recall: float
    accuracy: float = math.nan
    mean_ttcc_obs: float = math.nan


HAND_LABEL_COLUMNS = ("t_end_s", "x_end_m", "y_end_m")
# How far beyond the arena radius a labelled end may lie, as a fraction of the radius: a centre read
# off the video by hand may sit a little past the wall's inner face, a unit slip (99 for 0.99) or
# a swapped column lies far beyond.
HAND_LABEL_RADIUS_SLACK_FRAC = 0.1


def read_hand_labels(path: Path, *, arena_radius_m: float) -> list[HandPush]:
    """Hand-labelled push ends: header `t_end_s` (seconds of video time) and optional `x_end_m,y_end_m`
    (world metres, origin at the arena centre; both or neither per row, within `arena_radius_m`
    and its slack)."""
    refuse_special_file(path, "a hand-labelled push CSV")
    try:
        # utf-8-sig: spreadsheets often start their CSV exports with a byte-order mark.
        with Path(path).open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames:
                # "t_end_s, x_end_m, y_end_m" as typed by hand: the names without their spaces.
                reader.fieldnames = [name.strip() for name in reader.fieldnames]
            if not reader.fieldnames or "t_end_s" not in reader.fieldnames:
                raise InputError(f"{path}: hand-labelled push CSV needs a header with t_end_s")
            # Other columns (a note) are ignored, but a misspelt x_end_m would drop every position silently.
            misspelt = [n for n in reader.fieldnames if n not in HAND_LABEL_COLUMNS and re.match(r"(?i)[xy](_|$)", n)]
            if misspelt:
                raise InputError(
                    f"{path}: column{'s' if len(misspelt) > 1 else ''} {', '.join(misspelt)}: the positions' columns "
                    "are x_end_m and y_end_m (world metres)"
                )
            out = []
            for row in reader:
                line = reader.line_num  # the file's line, blank lines counted
                if None in row:  # DictReader's key for the fields beyond the header's
                    n = len(reader.fieldnames) + len(row[None])
                    raise InputError(
                        f"{path}: line {line}: {n} fields but the header has {len(reader.fieldnames)} "
                        "(a comma in a note? quote the note)"
                    )
                has_x, has_y = ((row.get(k) or "").strip() != "" for k in HAND_LABEL_COLUMNS[1:])
                if has_x != has_y:
                    raise InputError(f"{path}: line {line}: give both x_end_m and y_end_m or neither")
                not_numbers = InputError(f"{path}: line {line}: t_end_s/x_end_m/y_end_m must be finite numbers")
                try:
                    t_end_s = float(row["t_end_s"])
                    xy = (float(row["x_end_m"]), float(row["y_end_m"])) if has_x else None
                except (TypeError, ValueError):
                    raise not_numbers from None
                if not all(math.isfinite(v) for v in (t_end_s, *(xy or ()))):
                    raise not_numbers
                if t_end_s < 0:
                    raise InputError(f"{path}: line {line}: t_end_s must be >= 0 seconds of video time, got {t_end_s}")
                _check_inside_arena(xy, arena_radius_m, where=f"{path}: line {line}")
                out.append(HandPush(t_end_s, xy))
            return out
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text CSV file") from None


def _check_inside_arena(xy_m: tuple[float, float] | None, arena_radius_m: float, *, where: str) -> None:
    """InputError unless a labelled end position (world metres) lies within the arena radius and its slack."""
    if xy_m is None:
        return
    distance_m = math.hypot(*xy_m)
    if distance_m > (1 + HAND_LABEL_RADIUS_SLACK_FRAC) * arena_radius_m:
        raise InputError(
            f"{where}: end position ({xy_m[0]:g}, {xy_m[1]:g}) is {distance_m:.2f} m from the arena centre, "
            f"outside the log's arena (radius {arena_radius_m:g} m); x_end_m and y_end_m are world metres"
        )


def load_scene(log_path: Path, truth_path: Path) -> tuple[TuneScene, dict]:
    from pipeline.mcap_format import TOPIC_TRACKS
    from pipeline.mcap_read import read_log
    from pipeline.replay import logged_box_side_m, logged_run
    from recordings.truth import load_truth
    from tracking.evaluation import track_to_box_map

    config, run, arena, _ = logged_run(log_path)
    tracks_by_frame = [msg.value for msg in read_log(log_path, topics=[TOPIC_TRACKS], require=[TOPIC_TRACKS])]
    if not any(tracks_by_frame):
        # Every candidate would score the same F1 of nothing found: the search would be meaningless.
        raise InputError(f"{log_path}: log has no tracks (no box was detected in any frame); nothing to tune")
    radius = float(run.get("arena_radius_m", arena.radius_m))
    truth = hand = None
    mapping: dict[int, int] = {}
    if Path(truth_path).suffix.lower() == ".json":
        truth = load_truth(truth_path)
        _warn_if_another_videos(truth, truth_path, run)
        mapping = track_to_box_map(truth, tracks_by_frame)
    else:
        hand = read_hand_labels(truth_path, arena_radius_m=radius)
    _warn_if_truth_outlasts_log(truth_path, truth, hand, tracks_by_frame)
    side = logged_box_side_m(run)
    return TuneScene(str(log_path), tracks_by_frame, truth, hand, mapping, radius, arena.m_per_px, side), config


def _warn_if_another_videos(truth, truth_path: Path, run: dict) -> None:
    """`process`'s warning for a truth of another video, against the video the log's run info names."""
    from pipeline.process import warn_if_another_videos_truth

    info = _logged_video_info(run, truth)
    if info is not None:
        warn_if_another_videos_truth(truth, info, truth_path)


def _logged_video_info(run: dict, truth):
    """The `VideoInfo` of the video a log was made from: probed when the file is still readable;
    else from the frame rate the log records, the frame size and length taken as the truth's own
    (so only the rate is compared); None when the log records neither."""
    from pipeline.video import VideoInfo, probe_video

    video, fps = run.get("video"), run.get("fps")
    if isinstance(video, str) and Path(video).is_file():
        try:
            return probe_video(Path(video))
        except InputError:
            pass  # moved or replaced by something unreadable: fall back on the logged rate
    if not (isinstance(fps, int | float) and fps > 0):
        return None
    rendered = truth.video
    width, height = (rendered.width, rendered.height) if rendered is not None else (0, 0)
    return VideoInfo(Path(str(video)), width, height, float(fps), frame_count=0)


def _warn_if_truth_outlasts_log(truth_path: Path, truth, hand: list[HandPush] | None, tracks_by_frame) -> None:
    """Pushes ending after the log's last frame can only count as missed: say so when there are some
    (a log cut short, or the truth of a longer video)."""
    last_s = max((t.t_ns for frame in tracks_by_frame for t in frame[:1]), default=0) / NS_PER_S
    ends = [p.t_end_s for p in truth.pushes] if truth is not None else [h.t_end_s for h in hand or ()]
    late = sum(1 for t in ends if t > last_s + PUSH_MATCH_S)
    if late:
        warnings.warn(
            f"{truth_path}: {late} of {len(ends)} pushes end after the log's last frame ({last_s:.1f} s) and can only "
            "count as missed (a log cut short, or another video's truth?)",
            stacklevel=3,
        )


def detect(params, tracks_by_frame: list[list[Track]], m_per_px: float | None = None) -> list[PushEvent]:
    from tracking.push_detection import PushDetector

    detector = PushDetector(params.at_scale(m_per_px))
    out: list[PushEvent] = []
    for tracks in tracks_by_frame:
        out += detector.update(tracks)
    # End of stream, as `process` does: a box that stopped shortly before the last frame ends its push.
    return out + detector.finish()


def push_scores(scene: TuneScene, pushes: list[PushEvent]) -> tuple[int, int, int]:
    """(true positives, detected, true) for one scene."""
    from tracking.evaluation import match_pushes

    if scene.truth is not None:
        m = match_pushes(
            scene.truth, pushes, scene.track_to_box, side_m=float(np.mean([b.side_m for b in scene.truth.boxes]))
        )
        return m.matched, m.detected, m.true
    used: set[int] = set()
    tp = 0
    tol = HAND_LABEL_POS_TOL_R * scene.arena_radius_m
    for p in sorted(pushes, key=lambda e: e.t_end_ns):
        best = None
        for j, h in enumerate(scene.hand_pushes or []):
            if j in used or abs(p.t_end_ns / NS_PER_S - h.t_end_s) > PUSH_MATCH_S:
                continue
            if h.end_xy_m is not None and math.dist(p.end_xy_m, h.end_xy_m) > tol:
                continue
            if best is None or abs(h.t_end_s - p.t_end_ns / NS_PER_S) < abs(
                scene.hand_pushes[best].t_end_s - p.t_end_ns / NS_PER_S
            ):
                best = j
        if best is not None:
            used.add(best)
            tp += 1
    return tp, len(pushes), len(scene.hand_pushes or [])


def f1_of(scenes: list[TuneScene], params) -> tuple[float, float, float]:
    tp = det = true = 0
    for scene in scenes:
        a, b, c = push_scores(scene, detect(params, scene.tracks_by_frame, scene.m_per_px))
        tp, det, true = tp + a, det + b, true + c
    precision = tp / det if det else (1.0 if not true else 0.0)
    recall = tp / true if true else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return f1, precision, recall


# Not searched: the pixel floor of the rest radius is a property of the camera view, not of how people
# push; in views finer than 1.25 cm a pixel it has no effect, so a searched value would only drift.
# Guards against what the view does to centroids (pixel jitter, partial views), not pushing habits.
# Nor the far spell skipped before a rest (`max_excursion_s`): a bound on what an overshoot may look
# like rather than a push threshold, left as configured (and min_rest_s, which is searched, caps it).
NOT_SEARCHED = ("rest_radius_px", "min_round_trip_m", "max_excursion_s")


def tunable_fields(params) -> list[str]:
    """Positive float thresholds of the push parameters (the search space)."""
    return [
        f.name
        for f in fields(params)
        if f.name not in NOT_SEARCHED and isinstance(getattr(params, f.name), float) and getattr(params, f.name) > 0
    ]


def sample_candidates(default, n: int, rng: np.random.Generator) -> list:
    names = tunable_fields(default)
    out = [default]
    attempts = 0
    while len(out) < n and attempts < 50 * n:
        attempts += 1
        # Three significant digits: finer steps are below what F1 on a few scenes can tell apart.
        values = {k: float(f"{getattr(default, k) * SEARCH_FACTOR ** rng.uniform(-1, 1):.3g}") for k in names}
        try:
            out.append(dataclasses.replace(default, **values))
        except ConfigError:
            continue  # e.g. rest speed drawn above move speed
    return out


def downstream_scores(scenes: list[TuneScene], config: PipelineConfig, model) -> tuple[float, float]:
    """Mean on-line accuracy and TTCC (observations) over scenes with goal labels."""
    from models.dataset import labels_at
    from models.metrics import summarize
    from pipeline.downstream import DownstreamStages
    from pipeline.records import LABELS

    accs, ttccs = [], []
    for scene in scenes:
        if scene.truth is None:
            continue
        stages = DownstreamStages(
            config,
            arena_radius_m=scene.arena_radius_m,
            model=model,
            m_per_px=scene.m_per_px,
            box_side_m=scene.box_side_m,
        )
        estimates = []
        last = 0
        for tracks in scene.tracks_by_frame:
            if tracks:
                estimates += stages.on_tracks(tracks, frame=tracks[0].frame, t_ns=tracks[0].t_ns).estimates
                last = tracks[0].t_ns
        estimates += [e for step in stages.finish(last_t_ns=last) for e in step.estimates]
        if not estimates:
            continue
        t_s = np.array([e.t_ns / NS_PER_S for e in estimates])
        y_true = labels_at(scene.truth, t_s)
        y_pred = np.array([LABELS.index(e.label) for e in estimates])
        stats = summarize(y_true, y_pred, rate_hz=config.features.rate_hz)
        accs.append(stats["accuracy"])
        ttccs.append(stats["mean_ttcc_obs"])
    return (float(np.mean(accs)) if accs else math.nan, float(np.mean(ttccs)) if ttccs else math.nan)


def tune_push(
    logs: list[Path],
    *,
    truth_paths: list[Path],
    config: PipelineConfig | None,
    out_dir: Path,
    trials: int = 60,
    seed: int = 0,
    top_k: int = 5,
    jobs: int = 2,
    force: bool = False,
    progress: bool = True,
    config_path: Path | None = None,
) -> list[Candidate]:
    """Random search around the configured push parameters; the defaults are always candidate 0.
    `config_path`: the file `config` came from, which the outputs must not overwrite."""
    from pipeline.model_io import load_model

    if len(logs) != len(truth_paths):
        raise InputError(f"got {len(logs)} logs but {len(truth_paths)} --truth files; give one truth per log")
    if trials < 1:
        raise InputError("--trials must be >= 1")
    check_jobs(jobs, "--jobs")
    # The output folder first, before the logs are read (the search's first part of the work); a log
    # or truth that then fails to load leaves no folder behind that this run made.
    made = not Path(out_dir).exists()
    out_dir = prepare_out_dir(
        out_dir, force=force, files=TUNE_FILES, inputs=(*map(Path, logs), *map(Path, truth_paths), config_path)
    )
    with removed_if_left_empty(out_dir, made=made):
        scenes, logged_config = _load_scenes(logs, truth_paths)
    config = config if config is not None else config_from_dict(logged_config)
    rng = np.random.default_rng(seed)
    candidates = sample_candidates(config.push, trials, rng)
    scored, interrupted = _score_all(scenes, candidates, jobs=jobs, progress=progress)
    if interrupted and not scored:
        raise KeyboardInterrupt
    default = scored[0]
    ranked = sorted(scored, key=lambda c: (-c.f1, scored.index(c)))
    try:
        model = load_model(None, config)
    except (InputError, ConfigError):
        model = None
    downstream_stop = None
    if model is not None and not interrupted and any(s.truth is not None for s in scenes):
        scored, downstream_stop = _with_downstream_scores(scored, ranked[:top_k], scenes, config, model)
        default = scored[0]
        ranked = sorted(scored, key=lambda c: (-c.f1, scored.index(c)))
    best = ranked[0]
    writing_stopped = _write_outputs_whole(out_dir, ranked, default, best)
    shown = max(top_k, 10)
    # The search starts from the configured settings (--config, else the log's): "defaults" only
    # when they are the defaults.
    start = "defaults" if config.push == PipelineConfig.defaults().push else "starting settings"
    print(_format_table(ranked, default, shown=shown, start=start))
    if not all(math.isfinite(c.accuracy) for c in [*ranked[:shown], default]):
        print(
            "acc, TTCC: on-line accuracy and mean TTCC (observations) through the features and the CRF, for the "
            f"best {top_k} and the {start}; '-' where not run (a lower rank, truths without goal labels such "
            "as hand-labelled push ends, no model, or a search stopped early)"
        )
    print(
        f"best push F1 {best.f1:.3f} vs {start} {default.f1:.3f} ({best.f1 - default.f1:+.3f}); "
        f"best section written to {out_dir / 'push.toml'}"
    )
    if interrupted:
        print(
            f"tune-push: stopped after {len(scored)} of {len(candidates)} parameter sets; the table and "
            "push.toml rank those (no downstream scores)",
            file=sys.stderr,
        )
        raise KeyboardInterrupt
    if writing_stopped:
        print("tune-push: interrupted while writing its files; they were finished first", file=sys.stderr)
        raise KeyboardInterrupt
    if downstream_stop is not None:
        print(
            f"tune-push: stopped while scoring the leading sets downstream ({downstream_stop}); the table and "
            f"push.toml rank all {len(scored)} parameter sets by push F1",
            file=sys.stderr,
        )
        raise KeyboardInterrupt
    return ranked


def _with_downstream_scores(
    scored: list[Candidate], leading: list[Candidate], scenes: list[TuneScene], config: PipelineConfig, model
) -> tuple[list[Candidate], str | None]:
    """`scored` with the on-line accuracy and TTCC of the defaults (scored[0]) and the `leading` sets,
    in that order, and None; or, when Ctrl-C stops it, with those done so far and how far it got. The
    push F1 of every set is kept either way: it is what the search ranks by."""
    wanted = [scored[0], *(c for c in leading if c is not scored[0])]
    done: dict[int, tuple[float, float]] = {}
    stop = None
    try:
        for c in wanted:
            done[id(c)] = downstream_scores(scenes, config.replace(push=c.params), model)
    except KeyboardInterrupt:
        stop = f"{len(done)} of {len(wanted)} done"
    out = [
        dataclasses.replace(c, accuracy=done[id(c)][0], mean_ttcc_obs=done[id(c)][1]) if id(c) in done else c
        for c in scored
    ]
    return out, stop


def _load_scenes(logs: list[Path], truth_paths: list[Path]) -> tuple[list[TuneScene], dict]:
    """Every log's tracks with its truth, and the first log's configuration."""
    scenes = []
    logged_config = None
    for log, truth in zip(logs, truth_paths, strict=True):
        scene, scene_config = load_scene(Path(log), Path(truth))
        logged_config = scene_config if logged_config is None else logged_config
        scenes.append(scene)
    if not any(s.hand_pushes if s.truth is None else s.truth.pushes for s in scenes):
        # A scene without pushes still scores false detections, but with none anywhere every F1 is 0.
        raise InputError("no truth file holds a push: push F1 cannot rank the parameter sets")
    return scenes, logged_config


# Parameter sets per task sent to a worker. A set costs a worker about 0.1 s on a two-minute log (the
# sample's: 2000 sets in 150 s with two), so a task is a few seconds of work: a Ctrl-C keeps all but
# the sets in flight, and the scenes sent with each task (a few MB) cost a few per cent.
MAX_SETS_PER_CHUNK = 16


def _score_all(
    scenes: list[TuneScene], candidates: list, *, jobs: int, progress: bool
) -> tuple[list[Candidate], bool]:
    """Push F1 of every candidate (candidates are independent, so they spread over `jobs` processes)
    and whether Ctrl-C stopped it; then only the leading candidates, the defaults first, are scored."""
    # The scenes travel with each chunk of candidates: a few MB, against seconds of work per chunk.
    results: list = []
    interrupted = False
    try:
        ordered_map(
            functools.partial(f1_of, scenes),
            candidates,
            jobs,
            desc="tune-push",
            progress=progress,
            unit="set",
            chunksize=max(1, min(len(candidates) // (4 * jobs), MAX_SETS_PER_CHUNK)),
            done=results,
        )
    except KeyboardInterrupt:
        interrupted = True
    return [Candidate(p, *r) for p, r in zip(candidates, results, strict=False)], interrupted


def _format_table(ranked: list[Candidate], default: Candidate, *, shown: int, start: str = "defaults") -> str:
    """The first `shown` of `ranked`, and the starting set's row (`default`, tagged `start`) after them
    wherever it ranks, so the table always holds the reference the best is compared with."""
    names = tunable_fields(default.params)
    head = f"{'rank':>4} {'F1':>6} {'P':>6} {'R':>6} {'acc':>6} {'TTCC':>6}  " + " ".join(f"{n:>14}" for n in names)
    lines = [head]
    rows = list(enumerate(ranked[:shown], start=1))
    default_rank = next(i for i, c in enumerate(ranked, start=1) if c is default)
    if default_rank > shown:
        rows.append((default_rank, default))
    for i, c in rows:
        if i > shown:
            lines.append(f"{'...':>4}")
        tag = f" ({start})" if c is default else ""
        acc = f"{c.accuracy:6.3f}" if math.isfinite(c.accuracy) else f"{'-':>6}"
        ttcc = f"{c.mean_ttcc_obs:6.1f}" if math.isfinite(c.mean_ttcc_obs) else f"{'-':>6}"
        lines.append(
            f"{i:4d} {c.f1:6.3f} {c.precision:6.3f} {c.recall:6.3f} {acc} {ttcc}  "
            + " ".join(f"{getattr(c.params, n):14.4g}" for n in names)
            + tag
        )
    return "\n".join(lines)


def _write_outputs_whole(out_dir: Path, ranked: list[Candidate], default: Candidate, best: Candidate) -> bool:
    """`_write_outputs` with a Ctrl-C held until the files are written (a second one stops at once, and
    says which folder it left incomplete); returns whether a Ctrl-C came meanwhile."""
    from pipeline.process import deferred_sigint

    with deferred_sigint() as stop_requested:
        try:
            _write_outputs(out_dir, ranked, default, best)
        except KeyboardInterrupt:
            print(f"tune-push: interrupted while writing {out_dir}: its files may be incomplete", file=sys.stderr)
            raise
    return stop_requested()


def _write_outputs(out_dir: Path, ranked: list[Candidate], default: Candidate, best: Candidate) -> None:
    names = tunable_fields(default.params)
    with (out_dir / "tune_push.csv").open("w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["rank", "f1", "precision", "recall", "accuracy", "mean_ttcc_obs", "is_default", *names])
        for i, c in enumerate(ranked, start=1):
            writer.writerow(
                [
                    i,
                    f"{c.f1:.4f}",
                    f"{c.precision:.4f}",
                    f"{c.recall:.4f}",
                    f"{c.accuracy:.4f}",
                    f"{c.mean_ttcc_obs:.2f}",
                    int(c is default),
                    *(f"{getattr(c.params, n):.6g}" for n in names),
                ]
            )
    (out_dir / "push.toml").write_text(
        f"# best of {len(ranked)} candidates by push F1 ({best.f1:.3f}; defaults {default.f1:.3f})\n"
        + section_to_toml("push", best.params)
    )
    _plot(out_dir / "tune_push.png", ranked, names)


def _plot(path: Path, ranked: list[Candidate], names: list[str]) -> None:
    """F1 over the two thresholds it depends on most (largest rank correlation with F1)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import spearmanr

    f1 = np.array([c.f1 for c in ranked])
    values = {n: np.array([getattr(c.params, n) for c in ranked]) for n in names}

    def strength(n: str) -> float:
        if np.ptp(values[n]) == 0 or np.ptp(f1) == 0:
            return 0.0
        rho = spearmanr(values[n], f1).statistic
        return abs(float(rho)) if np.isfinite(rho) else 0.0

    pick = sorted(names, key=strength, reverse=True)[:2]
    fig, ax = plt.subplots(figsize=(6.5, 5))
    if len(pick) == 2:
        sc = ax.scatter(values[pick[0]], values[pick[1]], c=f1, cmap="viridis", s=40, edgecolors="k", linewidths=0.3)
        ax.scatter(
            [getattr(ranked[0].params, pick[0])],
            [getattr(ranked[0].params, pick[1])],
            marker="*",
            s=250,
            c="red",
            label="best",
        )
        ax.set_xlabel(pick[0])
        ax.set_ylabel(pick[1])
        fig.colorbar(sc, ax=ax, label="push F1")
        ax.legend(loc="best")
    ax.set_title("push F1 across candidate thresholds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
