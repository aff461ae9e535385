"""Library functions behind `boxintent synth` and `boxintent synth-dataset`.

I/O lives here: simulate (pure, `recordings.simulator`), write `truth.json` and, optionally,
render the video (`recordings.render.write_video`). When a video is written the scene is
simulated at the video's fps, so video frame k is truth index k.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from pipeline.errors import BoxIntentError, ConfigError
from pipeline.outputs import check_folder_path, written_whole
from recordings.simulator import box_counts, check_scene_args, simulate_scene, trial_seed
from recordings.truth import SceneTruth, save_truth

SIZE_MIN = (320, 240)
SIZE_MAX = (1920, 1080)
FPS_RANGE = (10.0, 30.0)
VIDEO_SUFFIX = {"mp4": ".mp4", "avi": ".avi"}
TRUTH_NAME = "truth.json"
VIDEO_STEM = "scene"


def parse_boxes_per_color(value: str | int | tuple[int, ...] | list[int]) -> tuple[int, int, int]:
    """'4' -> (4,4,4); '3,2,5' -> (3,2,5) as (R,G,B); ints and tuples pass through; each in 2..5."""
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(",")]
        try:
            nums = [int(p) for p in parts]
        except ValueError:
            raise ConfigError(f"boxes_per_color must be N or R,G,B integers such as 3,2,5, got {value!r}") from None
        if len(nums) == 1:
            return box_counts(nums[0])
        if len(nums) != 3:
            raise ConfigError(f"boxes_per_color needs one count or three (R,G,B), got {value!r}")
        return box_counts(tuple(nums))
    if isinstance(value, list):
        value = tuple(value)
    return box_counts(value)


def _check_video_args(size: tuple[int, int], fps: float, video_format: str, *, video: bool = True) -> None:
    """Before any file or folder is made: the size, rate and format, and with `video` what the
    renderer asks of the size besides (even sides)."""
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ConfigError(f"size must be (width, height) in pixels, got {size!r}") from None
    if not (SIZE_MIN[0] <= w <= SIZE_MAX[0] and SIZE_MIN[1] <= h <= SIZE_MAX[1]):
        raise ConfigError(
            f"size must be between {SIZE_MIN[0]}x{SIZE_MIN[1]} and {SIZE_MAX[0]}x{SIZE_MAX[1]}, got {w}x{h}"
        )
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
        raise ConfigError(f"fps must be in [{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}], got {fps!r}")
    if video_format not in VIDEO_SUFFIX:
        raise ConfigError(f"video_format must be one of {sorted(VIDEO_SUFFIX)}, got {video_format!r}")
    if video:
        from recordings.render import check_size

        check_size((w, h))


def _outputs(out_dir: Path, video: bool, video_format: str) -> tuple[Path, Path | None]:
    truth_path = out_dir / TRUTH_NAME
    video_path = out_dir / f"{VIDEO_STEM}{VIDEO_SUFFIX[video_format]}" if video else None
    return truth_path, video_path


def _refuse_overwrite(paths: list[Path], force: bool) -> None:
    if force:
        return
    existing = [str(p) for p in paths if p.exists()]
    if existing:
        verb = "exists" if len(existing) == 1 else "exist"
        raise BoxIntentError(f"{', '.join(existing)}: {verb}; pass --force to overwrite")


def _render(truth: SceneTruth, video_path: Path, *, size: tuple[int, int], fps: float, seed: int,
            progress: bool) -> None:
    """Render into a hidden partial file renamed into place when complete and read back whole, so
    that a render stopped midway (Ctrl-C) or cut short (a full disk) leaves no truncated video to be
    taken for a scene."""
    try:
        from recordings.render import write_video
    except ImportError as exc:
        raise BoxIntentError(f"video rendering is unavailable ({exc}); use --no-video") from None
    name = video_path.name
    with written_whole(video_path) as partial:
        try:
            info = write_video(truth, partial, size=(int(size[0]), int(size[1])), fps=float(fps), params=None,
                               seed=seed, progress=progress, label=name)
        except BoxIntentError as exc:
            raise BoxIntentError(str(exc).replace(str(partial), str(video_path))) from None  # the user's name
    truth.video = dataclasses.replace(info, file=name)


def _write_scene(out_dir: Path, *, seed: int, goals: int, size: tuple[int, int], fps: float,
                 counts: tuple[int, int, int], arena_radius_m: float, video: bool, video_format: str,
                 progress: bool) -> SceneTruth:
    truth_path, video_path = _outputs(out_dir, video, video_format)
    out_dir.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    # A long scene takes a while to simulate before its video starts (100 goals: tens of seconds).
    # Redrawn at every goal (mininterval 0): a goal takes a tenth of a second or more.
    with tqdm(total=goals, desc="simulating", unit="goal", file=sys.stderr, disable=not progress,
              leave=False, mininterval=0) as bar:
        truth = simulate_scene(seed=seed, goals=goals, rate_hz=float(fps), boxes_per_color=counts,
                               arena_radius_m=arena_radius_m, on_goal=bar.update)
    if video_path is not None:
        _render(truth, video_path, size=size, fps=fps, seed=seed, progress=progress)
    save_truth(truth, truth_path)
    return truth


def _summary(truth: SceneTruth, files: list[Path]) -> str:
    duration = float(truth.t_s[-1]) if truth.n_frames else 0.0
    return (
        f"{len(truth.goal_segments)} goal{'' if len(truth.goal_segments) == 1 else 's'}, {duration:.1f} s, "
        f"{len(truth.pushes)} push{'' if len(truth.pushes) == 1 else 'es'}, "
        f"{len(truth.boxes)} boxes -> {', '.join(str(f) for f in files)}"
    )


def synth_scene(
    out_dir: Path,
    *,
    seed: int,
    goals: int = 9,
    size: tuple[int, int] = (640, 480),
    fps: float = 15.0,
    boxes_per_color: str | int | tuple[int, int, int] = "4",
    arena_radius_m: float = 1.5,
    video: bool = True,
    video_format: str = "mp4",
    force: bool = False,
    progress: bool = True,
) -> SceneTruth:
    """Simulate one scene into `out_dir`: `truth.json` and, if `video`, `scene.mp4` / `scene.avi`.

    Refuses to overwrite existing outputs unless `force`; raises ConfigError for arguments out of
    range. Prints a one-line summary to stderr.
    """
    out_dir = Path(out_dir)
    counts = parse_boxes_per_color(boxes_per_color)
    check_scene_args(goals=goals, rate_hz=float(fps) if isinstance(fps, int | float) else fps,
                     arena_radius_m=arena_radius_m)
    _check_video_args(size, fps, video_format, video=video)
    check_folder_path(out_dir, str(out_dir))
    truth_path, video_path = _outputs(out_dir, video, video_format)
    files = [truth_path] + ([video_path] if video_path is not None else [])
    _refuse_overwrite(files, force)
    truth = _write_scene(out_dir, seed=seed, goals=goals, size=size, fps=fps, counts=counts,
                         arena_radius_m=arena_radius_m, video=video, video_format=video_format, progress=progress)
    print(f"synth: {_summary(truth, files)}", file=sys.stderr)
    return truth


def synth_dataset(
    out_dir: Path,
    *,
    trials: int = 9,
    seed: int = 0,
    goals: int = 9,
    size: tuple[int, int] = (640, 480),
    fps: float = 15.0,
    boxes_per_color: str | int | tuple[int, int, int] = "4",
    arena_radius_m: float = 1.5,
    video: bool = False,
    video_format: str = "mp4",
    force: bool = False,
    progress: bool = True,
) -> list[SceneTruth]:
    """Simulate `trials` scenes into `out_dir/trial_00/`, ...; trial i uses seed `seed * 1000 + i`.

    Same outputs per trial as `synth_scene`; all targets are checked for overwriting before
    anything is written. A progress bar over trials goes to stderr.
    """
    from tqdm import tqdm

    out_dir = Path(out_dir)
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"trials must be an integer >= 1, got {trials!r}")
    counts = parse_boxes_per_color(boxes_per_color)
    check_scene_args(goals=goals, rate_hz=float(fps) if isinstance(fps, int | float) else fps,
                     arena_radius_m=arena_radius_m)
    _check_video_args(size, fps, video_format, video=video)
    check_folder_path(out_dir, str(out_dir))
    dirs = [out_dir / f"trial_{i:02d}" for i in range(trials)]
    files: list[Path] = []
    for d in dirs:
        truth_path, video_path = _outputs(d, video, video_format)
        files += [truth_path] + ([video_path] if video_path is not None else [])
    _refuse_overwrite(files, force)
    truths = []
    for i, d in enumerate(tqdm(dirs, desc="trials", unit="trial", file=sys.stderr, disable=not progress)):
        truths.append(
            _write_scene(d, seed=trial_seed(seed, i), goals=goals, size=size, fps=fps, counts=counts,
                         arena_radius_m=arena_radius_m, video=video, video_format=video_format,
                         progress=False)
        )
    total_s = sum(float(t.t_s[-1]) for t in truths)
    pushes = sum(len(t.pushes) for t in truths)
    print(f"synth-dataset: {trials} trials, {trials * goals} goals, {total_s:.1f} s, {pushes} pushes -> {out_dir}",
          file=sys.stderr)
    return truths
