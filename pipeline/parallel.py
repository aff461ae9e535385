"""An ordered map over independent work items, in worker processes, with an optional progress bar."""

from __future__ import annotations

import multiprocessing
import signal
import sys
from collections.abc import Callable, Iterator, Sequence


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group: the parent stops the pool, the workers stay quiet.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def ordered_imap(fn: Callable, items: Sequence, jobs: int, *, chunksize: int = 1) -> Iterator:
    """fn(item) for item in items, in order, yielded as they finish; in a pool of `jobs` processes when
    jobs > 1 and there is more than one item. Stopping early (Ctrl-C, an error, or closing the
    generator) terminates the workers at once instead of waiting for the work they hold."""
    if jobs <= 1 or len(items) <= 1:
        for item in items:
            yield fn(item)
        return
    pool = multiprocessing.Pool(processes=jobs, initializer=_ignore_sigint)
    try:
        yield from pool.imap(fn, items, chunksize=chunksize)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def ordered_map(
    fn: Callable,
    items: Sequence,
    jobs: int,
    *,
    desc: str,
    progress: bool,
    unit: str = "it",
    chunksize: int = 1,
    done: list | None = None,
) -> list:
    """[fn(item) for item in items] through `ordered_imap`, with a tqdm bar on stderr when `progress`.
    `fn` and the items must pickle. `done`, when given, receives each result as it arrives, so a
    caller interrupted part-way still holds the results of the leading items."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)
    results = [] if done is None else done
    try:
        for r in ordered_imap(fn, items, jobs, chunksize=chunksize):
            results.append(r)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return results
