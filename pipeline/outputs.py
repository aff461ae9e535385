"""Output folder rules: refuse to mix runs, overwrite only with --force, never touch foreign files."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from pipeline.errors import BoxIntentError, InputError

RESULT_FILES = ("tracks.csv", "pushes.csv", "timeline.csv", "run.mcap", "timeline.png", "run.rrd")


def _same_file(src: Path | None, target: Path) -> bool:
    """True when both exist and are one file (links and different spellings included)."""
    return src is not None and Path(src).exists() and target.exists() and os.path.samefile(src, target)


def check_folder_path(folder: Path, name: str) -> None:
    """InputError, naming the output as `name`, when `folder` cannot become a folder because it, or
    a folder it would sit in, is a file."""
    for p in (folder, *folder.parents):
        if p.exists() or p.is_symlink():
            if not p.is_dir():
                raise InputError(f"{name}: {'' if p == folder else f'{p} '}is a file, not a folder")
            return


def run_writes(*, write_mcap: bool) -> tuple[str, ...]:
    """The RESULT_FILES a `process` or `replay` run writes into its folder itself (run.rrd goes
    where --rrd says and is checked there)."""
    return tuple(n for n in RESULT_FILES if n != "run.rrd" and (write_mcap or n != "run.mcap"))


def prepare_out_dir(
    out_dir: Path,
    *,
    force: bool,
    files: tuple[str, ...] = RESULT_FILES,
    inputs: tuple[Path | None, ...] = (),
    writes: tuple[str, ...] | None = None,
) -> Path:
    """Create `out_dir` if needed and check it is writable.

    Without `force`, a folder that already holds any of `files` is refused; with `force`, they are
    replaced: the run removes them when it starts writing (`clear_earlier_results`), so a run that
    stops early or writes fewer files leaves none of an earlier run's beside its own. Other files
    are never deleted. Nothing is removed here: a run refused on a later check keeps the earlier
    results. Any of `inputs` (files the run reads; None entries are skipped) that is one of the
    files this run `writes` (default: all of `files`) is refused, `force` or not.
    """
    out_dir = Path(out_dir)
    check_folder_path(out_dir, str(out_dir))
    for name in files if writes is None else writes:
        target = out_dir / name
        for src in inputs:
            if _same_file(src, target):
                raise InputError(f"--out {out_dir}: its {name} would overwrite the input {src}; choose another folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot create output directory ({exc.strerror})") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise InputError(f"{out_dir}: output directory is not writable")
    for name in files if writes is None else writes:
        _check_result_slot(out_dir / name)
    existing = [name for name in files if (out_dir / name).exists()]
    if existing and not force:
        raise BoxIntentError(
            f"{out_dir} already holds results ({', '.join(existing)}); pass --force to overwrite them"
        )
    return out_dir


def _check_result_slot(target: Path) -> None:
    """InputError when the result file `target` could not be written: a folder stands there, or a
    symbolic link to a folder or into a folder that does not exist. Checked before a forced run
    removes anything, so that such a run fails with the earlier results kept."""
    if target.is_symlink():
        real = target.resolve()
        if real.is_dir() or not real.parent.is_dir():
            raise InputError(f"{target}: is a link to {real}, where no file can be written")
    elif target.exists() and not target.is_file():
        raise InputError(f"{target}: is a folder (or another non-file) where the run writes a file; move it away")


def clear_earlier_results(
    out_dir: Path, files: tuple[str, ...] = RESULT_FILES, *, inputs: tuple[Path | None, ...] = ()
) -> None:
    """Remove those of `files` in `out_dir` that an earlier run left, when a run has passed every
    check and starts writing there (the folder `prepare_out_dir` accepted with `force`). A file
    that is one of the run's `inputs` (`replay_log(..., write_mcap=False)` into the log's own
    folder) stays, and so does a symbolic link: the user made it, and the run writes through it."""
    for name in files:
        target = Path(out_dir) / name
        if target.is_symlink() or any(_same_file(src, target) for src in inputs):
            continue
        if target.is_file():
            target.unlink()


def prepare_out_file(
    path: Path,
    *,
    force: bool,
    inputs: tuple[Path, ...] = (),
    flag: str = "",
    replaceable: Callable[[Path], bool] | None = None,
    kind: str = "",
) -> Path:
    """Check, before any work, that the output file `path` can be written.

    Its folder is created if needed and must accept a new file; an existing file is kept unless
    `force`, a folder at `path` is refused, and so is any of `inputs` (a typo that would overwrite the
    video or log being read). With `replaceable`, an existing file it rejects is kept even with
    `force`, and the message says it is not `kind` (e.g. "a boxintent model"). `flag` names the option
    in messages (e.g. "--rrd").
    """
    path = Path(path)
    name = f"{flag} {path}" if flag else str(path)
    if path.is_dir():
        raise InputError(f"{name}: is a directory, not a file")
    for src in inputs:
        if _same_file(src, path):
            raise InputError(f"{name}: would overwrite the input {src}")
    if replaceable is not None and path.is_file() and not replaceable(path):
        raise BoxIntentError(f"{name}: exists and is not {kind}; it is kept (choose another path)")
    if path.exists() and not force:
        raise BoxIntentError(f"{name}: exists; pass --force to overwrite it")
    parent = path.parent
    check_folder_path(parent, name)
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{name}: cannot create its folder {parent} ({exc.strerror})") from None
    try:
        # The check that counts: can a file be created here (permissions, read-only mounts)?
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".boxintent-probe-"):
            pass
    except OSError as exc:
        raise InputError(f"{name}: cannot write in {parent} ({exc.strerror})") from None
    return path


@contextmanager
def removed_if_left_empty(out_dir: Path, *, made: bool) -> Iterator[None]:
    """Remove `out_dir` when the block fails while the folder is one this run `made` (it did not exist
    before `prepare_out_dir`) and nothing has been written in it: an empty folder left by a run that
    stopped on its inputs would only be in the way of the next one."""
    try:
        yield
    except BaseException:
        if made and out_dir.is_dir() and not any(out_dir.iterdir()):
            out_dir.rmdir()
        raise


@contextmanager
def written_whole(path: Path) -> Iterator[Path]:
    """A hidden partial file beside `path` to write into, renamed onto `path` when the block ends
    without an error and removed otherwise: a write stopped midway (Ctrl-C, a full disk) leaves no
    cut-off file. Through a symbolic link at `path`, onto the file it names (a rename would replace
    the link). The partial file keeps `path`'s suffix, which some writers go by."""
    path = Path(path)
    target = path.resolve() if path.is_symlink() else path
    partial = target.with_name(f".{target.stem}.partial{target.suffix}")
    try:
        yield partial
        os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)
