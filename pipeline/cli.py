"""`boxintent` command line: parse arguments, call one library function, map errors to exit codes.

Heavy modules are imported inside each command so that `boxintent --help` stays instant.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from pipeline.errors import BoxIntentError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {text!r}") from None
    return w, h


def _arena_px(text: str) -> tuple[int, int, int]:
    try:
        cx, cy, r = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--arena-px must be CX,CY,R in integer pixels, got {text!r}") from None
    if r <= 0:
        raise argparse.ArgumentTypeError(f"--arena-px radius must be > 0, got {r}")
    return cx, cy, r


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


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same scene)")
    p.add_argument("--goals", type=int, default=9, help="goals per scene (default 9, as in the study)")
    p.add_argument("--size", type=_size, default=(640, 480), help="video size WxH (default 640x480)")
    p.add_argument("--fps", type=float, default=15.0, help="video frame rate (default 15)")
    p.add_argument(
        "--boxes-per-color",
        type=str,
        default="4",
        help="boxes of each colour: one number, or R,G,B counts such as 3,2,5 (default 4)",
    )
    p.add_argument("--arena-radius-m", type=float, default=1.5, help="arena floor radius in metres (default 1.5)")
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
    p.add_argument("out_dir", type=Path)
    _add_scene_args(p)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("synth-dataset", help="simulate a set of trials (the study used 9 trials of 9 goals)")
    p.add_argument("out_dir", type=Path)
    p.add_argument("--trials", type=int, default=9)
    _add_scene_args(p)
    p.set_defaults(func=cmd_synth_dataset)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except BoxIntentError as exc:
        print(f"boxintent {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"boxintent {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
