"""Scores of a label sequence against the truth: accuracy and the study's Time To Correct Classification.

TTCC (study IV.B): for each goal segment, the number of observations from the goal's start to
the first correct label that stays correct until the segment ends. A segment whose last label
is wrong has no such label: it counts its full length and is flagged `never_correct`, so the
mean can be read with and without those segments.

Which segments count: the study measures TTCC "after a goal change". The first segment of a
sequence is not preceded by a change, but it starts from the same position of no evidence
(nothing has moved yet), so `summarize` includes it in the headline numbers and also reports
the same numbers over change segments only (`*_change` keys).

Labels may be any comparable values (LABELS strings or their indices); sequences are 1-D.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class SegmentTTCC:
    """TTCC of one goal segment [start, end) in observation indices."""

    start: int
    end: int
    label: object
    ttcc_obs: int  # observations from `start` to the first steadily correct one (end - start if none)
    never_correct: bool  # no label in the segment stays correct through its end
    is_change: bool  # the segment follows a goal change (start > 0)

    @property
    def length(self) -> int:
        return self.end - self.start


def _as_1d(y: Sequence | np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(y)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    return arr


def accuracy(y_true: Sequence | np.ndarray, y_pred: Sequence | np.ndarray) -> float:
    """Fraction of observations labelled correctly; NaN for empty sequences."""
    yt = _as_1d(y_true, "y_true")
    yp = _as_1d(y_pred, "y_pred")
    if yt.shape != yp.shape:
        raise ValueError(f"y_true and y_pred differ in length: {yt.shape[0]} != {yp.shape[0]}")
    if yt.size == 0:
        return float("nan")
    return float(np.mean(yt == yp))


def segments(y_true: Sequence | np.ndarray) -> list[tuple[int, int]]:
    """Half-open [start, end) runs of equal labels, in order (a new segment at every label change)."""
    yt = _as_1d(y_true, "y_true")
    if yt.size == 0:
        return []
    change = np.flatnonzero(yt[1:] != yt[:-1]) + 1
    bounds = np.concatenate(([0], change, [yt.size])).tolist()
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def _check_bounds(bounds: Sequence[tuple[int, int]], n: int) -> list[tuple[int, int]]:
    out = [(int(a), int(b)) for a, b in bounds]
    prev = 0
    for a, b in out:
        if not (prev <= a < b <= n):
            raise ValueError(f"segment bounds must be increasing, non-empty and within [0, {n}], got {(a, b)}")
        prev = b
    return out


def ttcc(
    y_true: Sequence | np.ndarray,
    y_pred: Sequence | np.ndarray,
    *,
    segment_bounds: Sequence[tuple[int, int]] | None = None,
) -> list[SegmentTTCC]:
    """Per-segment TTCC. `segment_bounds` (default `segments(y_true)`) lets the caller pass the true
    goal segments when two consecutive goals share a label (then label changes would merge them)."""
    yt = _as_1d(y_true, "y_true")
    yp = _as_1d(y_pred, "y_pred")
    if yt.shape != yp.shape:
        raise ValueError(f"y_true and y_pred differ in length: {yt.shape[0]} != {yp.shape[0]}")
    bounds = segments(yt) if segment_bounds is None else _check_bounds(segment_bounds, yt.size)
    wrong = yt != yp
    out = []
    for start, end in bounds:
        wrong_idx = np.flatnonzero(wrong[start:end])
        if wrong_idx.size == 0:
            t, never = 0, False
        elif wrong_idx[-1] == end - start - 1:
            t, never = end - start, True
        else:
            # Steadily correct from just after the last wrong label.
            t, never = int(wrong_idx[-1]) + 1, False
        label = yt[start].item() if hasattr(yt[start], "item") else yt[start]
        out.append(SegmentTTCC(start, end, label, t, never, start > 0))
    return out


def earliest_evidence(
    y_true: Sequence | np.ndarray,
    first_move_index: Sequence[int | None],
    *,
    segment_bounds: Sequence[tuple[int, int]] | None = None,
) -> list[int]:
    """Per segment, the observations from its start until the first box of the new goal starts to move.

    No classifier can know the goal before then, so TTCC - bound is the delay that is the
    classifier's own. `first_move_index[k]` is the observation index of segment k's first move
    (None or negative: nothing moved, the bound is the whole segment). Clipped to [0, length].
    """
    yt = _as_1d(y_true, "y_true")
    bounds = segments(yt) if segment_bounds is None else _check_bounds(segment_bounds, yt.size)
    if len(first_move_index) != len(bounds):
        raise ValueError(f"first_move_index has {len(first_move_index)} entries for {len(bounds)} segments")
    out = []
    for (start, end), first in zip(bounds, first_move_index, strict=True):
        if first is None or first < 0:
            out.append(end - start)
        else:
            out.append(int(min(max(int(first) - start, 0), end - start)))
    return out


def first_index_at_or_after(t_obs_s: Sequence[float] | np.ndarray, t_query_s: Sequence[float]) -> list[int]:
    """Observation times (T,) ascending, query times (K,) -> index of the first observation at or after
    each query time (T when none): turns the truth's `t_first_move_s` into `first_move_index`."""
    t_obs = np.asarray(t_obs_s, dtype=float).reshape(-1)
    return np.searchsorted(t_obs, np.asarray(t_query_s, dtype=float), side="left").tolist()


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def summarize_sequences(
    y_true_list: Sequence[Sequence | np.ndarray],
    y_pred_list: Sequence[Sequence | np.ndarray],
    *,
    rate_hz: float,
    first_move_list: Sequence[Sequence[int | None]] | None = None,
    segment_bounds_list: Sequence[Sequence[tuple[int, int]] | None] | None = None,
) -> dict:
    """Pooled scores over several sequences (observations and segments pooled, as in the study).

    Returns a JSON-able dict; a mean over no segments is None. Keys: accuracy, n_obs,
    n_segments, mean_ttcc_obs, mean_ttcc_s, sd_ttcc_obs, n_never_correct, mean_ttcc_correct_obs
    (segments that became steadily correct only), the same with `_change` for change segments,
    and when first moves are given mean_bound_obs, mean_bound_s, mean_ttcc_minus_bound_obs.
    """
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    if len(y_true_list) != len(y_pred_list):
        raise ValueError("y_true_list and y_pred_list differ in length")
    n_seq = len(y_true_list)
    if first_move_list is not None and len(first_move_list) != n_seq:
        raise ValueError("first_move_list must have one entry per sequence")
    if segment_bounds_list is not None and len(segment_bounds_list) != n_seq:
        raise ValueError("segment_bounds_list must have one entry per sequence")
    n_obs = n_correct = 0
    segs: list[SegmentTTCC] = []
    bounds_obs: list[int] = []
    for k, (yt, yp) in enumerate(zip(y_true_list, y_pred_list, strict=True)):
        yt_a = _as_1d(yt, "y_true")
        yp_a = _as_1d(yp, "y_pred")
        sb = None if segment_bounds_list is None else segment_bounds_list[k]
        seq_segs = ttcc(yt_a, yp_a, segment_bounds=sb)
        n_obs += yt_a.size
        n_correct += int(np.count_nonzero(yt_a == yp_a))
        segs += seq_segs
        if first_move_list is not None:
            bounds_obs += earliest_evidence(yt_a, first_move_list[k], segment_bounds=sb)

    def block(sel: list[int], suffix: str) -> dict:
        t = [segs[i].ttcc_obs for i in sel]
        ok = [segs[i].ttcc_obs for i in sel if not segs[i].never_correct]
        mean_t = _mean(t)
        out = {
            f"n_segments{suffix}": len(sel),
            f"mean_ttcc_obs{suffix}": mean_t,
            f"mean_ttcc_s{suffix}": None if mean_t is None else mean_t / rate_hz,
            f"sd_ttcc_obs{suffix}": float(np.std(t)) if t else None,
            f"n_never_correct{suffix}": sum(1 for i in sel if segs[i].never_correct),
            f"mean_ttcc_correct_obs{suffix}": _mean(ok),
        }
        if first_move_list is not None:
            b = [bounds_obs[i] for i in sel]
            mean_b = _mean(b)
            out[f"mean_bound_obs{suffix}"] = mean_b
            out[f"mean_bound_s{suffix}"] = None if mean_b is None else mean_b / rate_hz
            out[f"mean_ttcc_minus_bound_obs{suffix}"] = _mean([t[j] - b[j] for j in range(len(sel))])
        return out

    summary: dict = {"accuracy": n_correct / n_obs if n_obs else None, "n_obs": n_obs, "rate_hz": rate_hz}
    summary.update(block(list(range(len(segs))), ""))
    summary.update(block([i for i, s in enumerate(segs) if s.is_change], "_change"))
    return summary


def summarize(
    y_true: Sequence | np.ndarray,
    y_pred: Sequence | np.ndarray,
    *,
    rate_hz: float,
    first_move_index: Sequence[int | None] | None = None,
    segment_bounds: Sequence[tuple[int, int]] | None = None,
) -> dict:
    """`summarize_sequences` for one sequence."""
    return summarize_sequences(
        [y_true],
        [y_pred],
        rate_hz=rate_hz,
        first_move_list=None if first_move_index is None else [first_move_index],
        segment_bounds_list=None if segment_bounds is None else [segment_bounds],
    )
