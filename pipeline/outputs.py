"""Output folder rules: refuse to mix runs, overwrite only with --force, never touch foreign files."""

from __future__ import annotations

import os
from pathlib import Path

from pipeline.errors import BoxIntentError, InputError

RESULT_FILES = ("tracks.csv", "pushes.csv", "timeline.csv", "run.mcap", "timeline.png", "run.rrd")


def prepare_out_dir(out_dir: Path, *, force: bool, files: tuple[str, ...] = RESULT_FILES) -> Path:
    """Create `out_dir` if needed and check it is writable.

    Without `force`, a folder that already holds any of `files` is refused; with `force`, those
    files are overwritten when the new run writes them. Other files are never deleted.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot create output directory ({exc.strerror})") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise InputError(f"{out_dir}: output directory is not writable")
    existing = [name for name in files if (out_dir / name).exists()]
    if existing and not force:
        raise BoxIntentError(
            f"{out_dir} already holds results ({', '.join(existing)}); pass --force to overwrite them"
        )
    return out_dir
