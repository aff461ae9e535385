"""An ordered map over independent work items, in worker processes, with an optional progress bar."""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor


def ordered_map(
    fn: Callable,
    items: Sequence,
    jobs: int,
    *,
    desc: str,
    progress: bool,
    unit: str = "it",
    chunksize: int = 1,
) -> list:
    """[fn(item) for item in items], in a pool of `jobs` processes when jobs > 1 and there is more
    than one item; a tqdm bar on stderr when `progress`. `fn` and the items must pickle."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)
    results = []
    try:
        if jobs <= 1 or len(items) <= 1:
            for item in items:
                results.append(fn(item))
                if bar is not None:
                    bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                for r in pool.map(fn, items, chunksize=chunksize):
                    results.append(r)
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return results
