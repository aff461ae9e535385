import pytest

from pipeline.parallel import ordered_map


def _square(x: int) -> int:
    return x * x


@pytest.mark.parametrize("jobs", [1, 2])
@pytest.mark.parametrize("chunksize", [1, 3])
def test_results_keep_the_items_order_serial_or_in_processes(jobs, chunksize):
    items = list(range(11, 0, -1))
    got = ordered_map(_square, items, jobs, desc="t", progress=False, chunksize=chunksize)
    assert got == [x * x for x in items]


def test_progress_bar_counts_every_item(capsys):
    assert ordered_map(_square, [1, 2, 3], 1, desc="squares", progress=True, unit="n") == [1, 4, 9]
    err = capsys.readouterr().err
    assert "squares" in err and "3/3" in err


def test_an_error_in_a_worker_reaches_the_caller():
    with pytest.raises(ZeroDivisionError):
        ordered_map(lambda x: 1 // x, [1, 0], 1, desc="t", progress=False)


def _slow(x: int) -> int:
    import time

    time.sleep(0.5)
    return x


def test_stopping_early_ends_the_workers_without_running_the_rest():
    import time

    from pipeline.parallel import ordered_imap

    # 40 items of 0.5 s on 2 workers: 10 s of work. Closing after the first result must not wait for it.
    gen = ordered_imap(_slow, list(range(40)), 2)
    assert next(gen) == 0
    t0 = time.perf_counter()
    gen.close()
    assert time.perf_counter() - t0 < 5.0


def _dies_at_three(x: int) -> int:
    import os
    import signal

    if x == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return x


def test_a_worker_killed_mid_map_is_an_error_not_a_hang():
    from concurrent.futures.process import BrokenProcessPool

    with pytest.raises(BrokenProcessPool):
        ordered_map(_dies_at_three, list(range(6)), 2, desc="t", progress=False)
