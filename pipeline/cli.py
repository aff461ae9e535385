"""`boxintent` command line: parse arguments, call one library function, map errors to exit codes.

Heavy modules are imported inside each command so that `boxintent --help` stays instant.
"""

from __future__ import annotations

import argparse
import errno
import os
import re
import signal
import sys
import warnings
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from pipeline.errors import BoxIntentError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {text!r}") from None
    return w, h


def _boxes_per_color(text: str) -> tuple[int, int, int]:
    from pipeline.errors import ConfigError
    from recordings.synth import parse_boxes_per_color

    try:
        return parse_boxes_per_color(text)
    except ConfigError as exc:
        # argparse names the flag itself: "argument --boxes-per-color: ...".
        raise argparse.ArgumentTypeError(re.sub(r"^boxes_per_color:? ?", "", str(exc))) from None


def _arena_px(text: str) -> tuple[int, int, int]:
    try:
        cx, cy, r = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--arena-px must be CX,CY,R in integer pixels, got {text!r}") from None
    if r <= 0:
        raise argparse.ArgumentTypeError(f"--arena-px radius must be > 0, got {r}")
    return cx, cy, r


def _int_at_least(low: int, high: int | None = None):
    """An argparse type: an integer in [low, high] (no upper bound when high is None)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
            raise argparse.ArgumentTypeError(f"must be {bound}, got {value}")
        return value

    return parse


# The frame rates `synth` renders (recordings.synth.FPS_RANGE, not imported here: it is slow to load).
SYNTH_FPS_RANGE = (10.0, 30.0)


def _fps(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of frames per second, got {text!r}") from None
    lo, hi = SYNTH_FPS_RANGE
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"must be in [{lo:g}, {hi:g}] frames per second, got {text}")
    return value


def _out_path(text: str) -> Path:
    """An argparse type for every output file or folder: an empty string is refused, as Path("") is
    the current folder and the outputs would land there unasked."""
    if not text:
        raise argparse.ArgumentTypeError("must be a non-empty path, got ''")
    return Path(text)


_seed = _int_at_least(0, 2**32 - 1)
_jobs = _int_at_least(1, 64)  # pipeline.parallel.MAX_JOBS
_count = _int_at_least(1)


def _package_version() -> str:
    try:
        return version("boxintent")
    except PackageNotFoundError:
        return "unknown"


# --- commands ---------------------------------------------------------------------------------


def cmd_synth(args: argparse.Namespace) -> int:
    from recordings.synth import synth_scene

    synth_scene(
        args.out_dir,
        seed=args.seed,
        goals=args.goals,
        size=args.size,
        fps=args.fps,
        boxes_per_color=args.boxes_per_color,
        arena_radius_m=args.arena_radius_m,
        video=not args.no_video,
        video_format=args.format,
        force=args.force,
    )
    return 0


def cmd_synth_dataset(args: argparse.Namespace) -> int:
    from recordings.synth import synth_dataset

    synth_dataset(
        args.out_dir,
        trials=args.trials,
        seed=args.seed,
        goals=args.goals,
        size=args.size,
        fps=args.fps,
        boxes_per_color=args.boxes_per_color,
        arena_radius_m=args.arena_radius_m,
        video=not args.no_video,
        video_format=args.format,
        force=args.force,
    )
    return 0


def _config(args: argparse.Namespace):
    from pipeline.config import load_config

    return load_config(getattr(args, "config", None))


def cmd_process(args: argparse.Namespace) -> int:
    from pipeline.process import process_video

    summary = process_video(
        args.video,
        out_dir=args.out,
        config=_config(args),
        model_path=args.model,
        config_path=args.config,
        arena_px=args.arena_px,
        arena_radius_m=args.arena_radius_m,
        force=args.force,
        write_mcap=not args.no_mcap,
        log_images_every=args.log_images,
        log_views_every=args.log_views,
        rerun_spawn=args.rerun,
        rrd_path=args.rrd,
        truth_path=args.truth,
        progress=not args.quiet,
        max_frames=args.max_frames,
    )
    return 130 if summary.interrupted else 0


def cmd_config(args: argparse.Namespace) -> int:
    from pipeline.config import config_to_toml

    print(config_to_toml(_config(args)), end="")
    return 0


def cmd_eval_tracking(args: argparse.Namespace) -> int:
    from tracking.evaluation import eval_tracking

    eval_tracking(
        args.scene_dirs,
        config=_config(args),
        out_csv=args.out_csv,
        force=args.force,
        inputs=(args.config,),
        progress=not args.quiet,
    )
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from models.training import (
        DEFAULT_IMPROVISER_TRIALS,
        DEFAULT_NUDGER_TRIALS,
        DEFAULT_ORGANIZER_TRIALS,
        DEFAULT_TRAINING,
        DEFAULT_TRIALS,
        train_default,
    )
    from pipeline.model_io import DEFAULT_MODEL_PATH

    train_default(
        DEFAULT_MODEL_PATH if args.out is None else args.out,
        inputs=(args.config,),
        trials=DEFAULT_TRIALS if args.trials is None else args.trials,
        goals=args.goals,
        seed=args.seed,
        config=_config(args),
        vary_person=not args.default_person,
        nudger_trials=DEFAULT_NUDGER_TRIALS if args.nudger_trials is None else args.nudger_trials,
        improviser_trials=DEFAULT_IMPROVISER_TRIALS if args.improviser_trials is None else args.improviser_trials,
        organizer_trials=DEFAULT_ORGANIZER_TRIALS if args.organizer_trials is None else args.organizer_trials,
        training=DEFAULT_TRAINING if args.training is None else args.training,
        force=args.force,
    )
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from models.experiments import run_study

    run_study(
        args.out,
        trials=args.trials,
        goals=args.goals,
        seed=args.seed,
        jobs=args.jobs,
        config=_config(args),
        video_dirs=args.videos,
        force=args.force,
        config_path=args.config,
    )
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from pipeline.replay import replay_log

    summary = replay_log(
        args.log,
        start=args.start,
        out_dir=args.out,
        config=_config(args) if args.config else None,
        model_path=args.model,
        force=args.force,
        config_path=args.config,
    )
    return 130 if summary.interrupted else 0


def cmd_view(args: argparse.Namespace) -> int:
    from pipeline.rerun_sink import replay_log_to_rerun

    n = replay_log_to_rerun(args.log, rrd_path=args.rrd, spawn=args.rrd is None, force=args.force)
    where = f"wrote {args.rrd}" if args.rrd is not None else "streamed to the viewer"
    print(f"{where}: {n} messages of {args.log}", file=sys.stderr)
    return 0


def cmd_mcap_repair(args: argparse.Namespace) -> int:
    from pipeline.mcap_read import checked_log_path, is_complete_log, log_info, repair_log
    from pipeline.outputs import prepare_out_file

    checked_log_path(args.src)
    # The log itself may be the destination (repaired in place), with --force as for any existing file.
    prepare_out_file(args.dst, force=args.force, flag="OUT")
    cut_short = not is_complete_log(args.src)
    n = repair_log(args.src, args.dst)
    if n == 0:
        warnings.warn(f"{args.src} holds no message (the run was stopped before logging any)", stacklevel=1)
    kept = f"{n} messages"
    if cut_short:
        span = log_info(args.dst).get("end_ns")
        until = f" up to {span / 1e9:.1f} s of video" if span is not None else ""
        kept += f"{until} (the log had no footer: kept up to its last complete chunk)"
    print(f"wrote {args.dst}: {kept}", file=sys.stderr)
    return 0


def cmd_tune_push(args: argparse.Namespace) -> int:
    from pipeline.tune_push import tune_push

    if not args.logs:
        raise BoxIntentError("no logs given: put the RUN.mcap files before --truth (--truth takes every path after it)")
    tune_push(
        args.logs,
        truth_paths=args.truth,
        config=_config(args) if args.config else None,
        out_dir=args.out,
        trials=args.trials,
        seed=args.seed,
        jobs=args.jobs,
        force=args.force,
        progress=not args.quiet,
        config_path=args.config,
    )
    return 0


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=_seed, default=0, help="random seed >= 0 (same seed, same scene)")
    p.add_argument("--goals", type=_count, default=9, help="goals per scene (default %(default)s, as in the study)")
    p.add_argument("--size", type=_size, default=(640, 480), help="video size WxH (default 640x480)")
    lo, hi = SYNTH_FPS_RANGE
    p.add_argument("--fps", type=_fps, default=15.0, help=f"video frame rate, {lo:g}-{hi:g} (default %(default)g)")
    p.add_argument(
        "--boxes-per-color",
        type=_boxes_per_color,
        default="4",
        help="boxes of each colour: one number, or R,G,B counts such as 3,2,5 (default %(default)s)",
    )
    p.add_argument("--arena-radius-m", type=float, default=1.5, help="arena floor radius, metres (default %(default)g)")
    p.add_argument("--no-video", action="store_true", help="positions only (no rendering)")
    p.add_argument("--format", choices=("mp4", "avi"), default="mp4", help="mp4 (mp4v) or avi (MJPG)")
    p.add_argument("--force", action="store_true", help="overwrite files this tool wrote before")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="boxintent",
        description="Watch overhead video of box pushing and say, on-line, which goal the person is after.",
    )
    parser.add_argument("--version", action="version", version=f"boxintent {_package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("synth", help="simulate one box-pushing scene and render its video + ground truth")
    p.add_argument("out_dir", type=_out_path, metavar="OUT_DIR")
    _add_scene_args(p)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("synth-dataset", help="simulate a set of trials (the study used 9 trials of 9 goals)")
    p.add_argument("out_dir", type=_out_path, metavar="OUT_DIR")
    p.add_argument("--trials", type=_count, default=9, help="scenes to simulate (default %(default)s)")
    _add_scene_args(p)
    p.set_defaults(func=cmd_synth_dataset)

    p = sub.add_parser("process", help="video file -> tracks, pushes, on-line intent timeline (+ MCAP log)")
    p.add_argument("video", type=Path)
    p.add_argument("--out", type=_out_path, required=True, help="output directory")
    p.add_argument(
        "--arena-px",
        type=_arena_px,
        default=None,
        metavar="CX,CY,R",
        help="arena floor edge in pixels (skips automatic calibration)",
    )
    p.add_argument("--arena-radius-m", type=float, default=1.5, help="arena floor radius, metres (default %(default)g)")
    p.add_argument("--model", type=Path, default=None, help="intent model (default: the shipped one)")
    p.add_argument("--config", type=Path, default=None, help="TOML configuration (see `boxintent config --defaults`)")
    p.add_argument(
        "--truth", type=Path, default=None, help="ground truth JSON: adds it to the plot, prints accuracy/TTCC"
    )
    p.add_argument(
        "--log-images",
        type=int,
        default=None,
        metavar="N",
        help="log every Nth frame's image to the MCAP log (default: one per observation; 0: none)",
    )
    p.add_argument(
        "--log-views",
        type=int,
        default=None,
        metavar="N",
        help="draw the Foxglove views (image annotations, world scene) every Nth frame "
        "(default: on the logged images; one per observation without images)",
    )
    p.add_argument("--no-mcap", action="store_true", help="do not write run.mcap")
    p.add_argument("--rerun", action="store_true", help="stream live to a spawned rerun viewer")
    p.add_argument(
        "--rrd",
        type=_out_path,
        default=None,
        help="save a rerun recording to this .rrd file (--force to overwrite one)",
    )
    p.add_argument("--max-frames", type=_count, default=None, help="stop after this many frames")
    p.add_argument("--force", action="store_true", help="overwrite results of an earlier run in --out (and --rrd)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no line on the arena and box size found")
    p.set_defaults(func=cmd_process)

    p = sub.add_parser("replay", help="re-run downstream stages from an MCAP log, without the video")
    p.add_argument("log", type=Path, help="run.mcap from `boxintent process`")
    p.add_argument(
        "--from",
        dest="start",
        choices=("detections", "tracks", "features"),
        default="detections",
        help="first stage re-run: tracking (detections, the default), push detection (tracks) or the model (features)",
    )
    p.add_argument("--out", type=_out_path, required=True, help="output directory (the same files as `process` writes)")
    p.add_argument("--config", type=Path, default=None, help="TOML configuration (default: the one in the log)")
    p.add_argument("--model", type=Path, default=None, help="intent model (default: the shipped one)")
    p.add_argument("--force", action="store_true", help="overwrite results of an earlier run in --out")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("view", help="replay an MCAP log into rerun (live viewer, or --rrd FILE)")
    p.add_argument("log", type=Path, help="run.mcap from `boxintent process` or `replay`")
    p.add_argument(
        "--rrd", type=_out_path, default=None, help="save the recording to this .rrd file instead of a viewer"
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing --rrd file")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("mcap-repair", help="rewrite a truncated MCAP log into a valid indexed file")
    p.add_argument("src", type=Path, metavar="IN", help="the truncated log")
    p.add_argument(
        "dst", type=_out_path, metavar="OUT", help="where to write the repaired log (may be IN itself, with --force)"
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing OUT")
    p.set_defaults(func=cmd_mcap_repair)

    p = sub.add_parser("tune-push", help="search push-detection thresholds by replaying logs against ground truth")
    p.add_argument("logs", type=Path, nargs="*", help="run.mcap files from `boxintent process` (before --truth)")
    p.add_argument(
        "--truth",
        type=Path,
        nargs="+",
        required=True,
        help="one per log: truth.json from `boxintent synth` or a CSV of push end times",
    )
    p.add_argument("--out", type=_out_path, required=True, help="folder for tune_push.csv, push.toml, tune_push.png")
    p.add_argument(
        "--config", type=Path, default=None, help="TOML configuration to search around (default: the first log's)"
    )
    p.add_argument("--trials", type=_count, default=60, help="parameter sets to try (default %(default)s)")
    p.add_argument("--jobs", type=_jobs, default=2, help="worker processes, 1-64 (default %(default)s)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed >= 0 of the search (default %(default)s)")
    p.add_argument("--force", action="store_true", help="overwrite an earlier search's files in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_tune_push)

    p = sub.add_parser("eval-tracking", help="score perception on rendered scenes (MOTA, IDF1, push F1)")
    p.add_argument("scene_dirs", type=Path, nargs="+", help="folders from `boxintent synth` (scene video + truth.json)")
    p.add_argument("--config", type=Path, default=None, help="TOML configuration (default: the defaults)")
    p.add_argument("--out-csv", type=_out_path, default=None, help="also write the per-scene table as CSV")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out-csv file")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_eval_tracking)

    p = sub.add_parser("train", help="rebuild the intent model from simulated position-level trials")
    p.add_argument(
        "--out", type=_out_path, default=None, help="model file (default: the shipped model, which `process` uses)"
    )
    p.add_argument("--trials", type=_count, default=None, help="simulated trials (default 27)")
    p.add_argument(
        "--default-person",
        action="store_true",
        help="every trial with the simulator's default person (default: one person drawn per trial)",
    )
    p.add_argument("--goals", type=_count, default=9, help="goals per trial (default %(default)s)")
    p.add_argument(
        "--nudger-trials",
        type=_int_at_least(0),
        default=None,
        help="trials of 3-5 goals of a second simulated person, recordings.nudger, added to the others (default 54)",
    )
    p.add_argument(
        "--improviser-trials",
        type=_int_at_least(0),
        default=None,
        help="trials of 3-5 goals of a third simulated person, recordings.improviser, added to the others (default 54)",
    )
    p.add_argument(
        "--organizer-trials",
        type=_int_at_least(0),
        default=None,
        help="trials of 3-5 goals of a fourth simulated person, recordings.organizer, added to the others (default 0)",
    )
    p.add_argument("--seed", type=_seed, default=1000, help="random seed >= 0 of the trials (default %(default)s)")
    p.add_argument(
        "--training", choices=("piecewise", "joint"), default=None,
        help="CRF training: piecewise, each factor by its own likelihood (default), or joint, the whole chain's",
    )
    p.add_argument("--config", type=Path, default=None, help="TOML configuration ([features], [push] used)")
    p.add_argument("--force", action="store_true", help="overwrite an existing model file")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="the study's experiments: LOOCV over trials, feature sets x windows")
    p.add_argument("--out", type=_out_path, required=True, help="report folder (report.md, PNG figures, results.json)")
    p.add_argument("--trials", type=_count, default=9, help="simulated trials, one fold each (default %(default)s)")
    p.add_argument("--goals", type=_count, default=9, help="goals per trial (default %(default)s)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed >= 0 of the trials (default %(default)s)")
    p.add_argument("--jobs", type=_jobs, default=2, help="worker processes, 1-64 (default %(default)s)")
    p.add_argument("--force", action="store_true", help="overwrite an earlier report in --out")
    p.add_argument(
        "--videos",
        type=Path,
        nargs="+",
        default=None,
        metavar="SCENE_DIR",
        help="also evaluate through perception on these rendered scene folders",
    )
    p.add_argument(
        "--config", type=Path, default=None, help="TOML configuration ([features], [push]; all stages with --videos)"
    )
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("config", help="print the configuration as TOML with comments")
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--defaults", action="store_true", help="print the defaults, the start of a file (also printed with no flag)"
    )
    which.add_argument("--config", type=Path, default=None, help="print this file's effective configuration")
    p.set_defaults(func=cmd_config)

    return parser


# Errors that only writing raises; an open file's write names no path, so the command's output is named.
_WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
_OUTPUT_ARGS = ("out_csv", "out", "out_dir", "dst", "rrd")


def _output_path(args: argparse.Namespace) -> str | None:
    """The output file or folder the command was given, the first of `_OUTPUT_ARGS` set."""
    for name in _OUTPUT_ARGS:
        value = getattr(args, name, None)
        if value is not None:
            return str(value)
    return None


# Options whose value may start with a minus sign (an arena centre left of or above the frame).
_SIGNED_VALUE_OPTIONS = ("--arena-px",)
_SIGNED_TRIPLE = re.compile(r"^-[\d.]+,-?[\d.]+,-?[\d.]+$")  # not only integers: _arena_px says what is wrong


def _attach_signed_values(argv: list[str]) -> list[str]:
    """`--arena-px -10,120,200` -> `--arena-px=-10,120,200`: argparse reads a value starting with
    '-' (and not a plain number) as an option and would say the option has no value."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        # An abbreviated flag too, as argparse accepts (--arena-p; "--arena-" could be --arena-radius-m).
        flag = next((o for o in _SIGNED_VALUE_OPTIONS if argv[i].startswith(o[:-1]) and o.startswith(argv[i])), None)
        if flag is not None and i + 1 < len(argv) and _SIGNED_TRIPLE.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def _command_parser(parser: argparse.ArgumentParser, command: str | None) -> argparse.ArgumentParser:
    """The sub-parser of `command` (the top-level parser when there is none)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            return action.choices[command]
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv_list = _attach_signed_values(list(sys.argv[1:] if argv is None else argv))
    args, unknown = parser.parse_known_args(argv_list)
    if unknown:
        # The command's own parser says it, with the command's usage line and name, as for any bad flag
        # (the top-level one when the unknown flag comes before the command).
        command = getattr(args, "command", None)
        before = command is not None and command in argv_list and argv_list.index(unknown[0]) < argv_list.index(command)
        owner = parser if before else _command_parser(parser, command)
        owner.error(f"unrecognized arguments: {' '.join(unknown)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2

    def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
        # A user reads warnings about their input, not the source line that raised them.
        print(f"boxintent {args.command}: warning: {message}", file=sys.stderr)

    # FFmpeg's own log lines ("moov atom not found", ...) would precede the one-line error that
    # says the same thing about the user's file; a user who sets the variable keeps their level.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    prefix = f"boxintent {args.command}: error: "
    try:
        with warnings.catch_warnings():
            warnings.showwarning = show_warning
            code = int(args.func(args) or 0)
            # A piped stdout holds the printout in its buffer: written now, a reader that has gone
            # shows here, not in the interpreter's flush at exit.
            sys.stdout.flush()
            return code
    except BoxIntentError as exc:
        print(f"{prefix}{exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        # The program reading the printout stopped reading (`| head`): the run's files are written
        # before the printout, so there is nothing to report; the status is a SIGPIPE exit's, as
        # other tools in such a pipe give. What is left in stdout's buffer would fail again at exit:
        # stdout goes nowhere now.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except OSError as exc:
        # The file system refused (permissions, a full disk, a folder where a file should be):
        # the user's environment, not a bug, so one line naming the path.
        path = exc.filename or (_output_path(args) if exc.errno in _WRITE_ERRNOS else None)
        where = f"{path}: " if path else ""
        print(f"{prefix}{where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"boxintent {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if argv is None:
            # Run as the program, only the interpreter's exit is left: a Ctrl-C now (a third press
            # while it stops) would end it by SIGINT instead of with the status just decided.
            signal.signal(signal.SIGINT, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
