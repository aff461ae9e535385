"""An ordered map over independent work items, in worker processes, with an optional progress bar."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor

from pipeline.errors import ConfigError

MAX_JOBS = 64


def check_jobs(jobs: object, flag: str = "jobs") -> None:
    """ConfigError unless `jobs` is a worker-process count in [1, MAX_JOBS]."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= MAX_JOBS:
        raise ConfigError(f"{flag} must be an integer in [1, {MAX_JOBS}], got {jobs!r}")


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group: the parent stops the pool, the workers stay quiet.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def ordered_imap(fn: Callable, items: Sequence, jobs: int, *, chunksize: int = 1) -> Iterator:
    """fn(item) for item in items, in order, yielded as they finish; in a pool of `jobs` processes when
    jobs > 1 and there is more than one item. A worker that dies raises BrokenProcessPool here.
    Stopping early (Ctrl-C, an error, or closing the generator) ends the workers at once instead of
    waiting for the chunks they hold."""
    if jobs <= 1 or len(items) <= 1:
        for item in items:
            yield fn(item)
        return
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint)
    finished = False
    try:
        # Submitted by hand rather than with `pool.map`, whose iterator cancels the pending futures
        # when it stops early: Python 3.11's executor then fails them again and prints tracebacks.
        step = max(1, int(chunksize))
        futures = [pool.submit(_run_chunk, fn, items[i : i + step]) for i in range(0, len(items), step)]
        for future in futures:
            yield from future.result()
        finished = True
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:
            _stop_now(pool)


def _run_chunk(fn: Callable, chunk: Sequence) -> list:
    return [fn(item) for item in chunk]


def _stop_now(pool: ProcessPoolExecutor) -> None:
    # The executor has no public way to end running work: end its worker processes; it then marks
    # itself broken, fails the pending work and its manager thread exits.
    workers = list((getattr(pool, "_processes", None) or {}).values())
    for process in workers:
        process.terminate()
    for process in workers:
        process.join(timeout=5.0)
    pool.shutdown(wait=False)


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
