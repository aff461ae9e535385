import json
import math

import pytest

from models.metrics import (
    accuracy,
    earliest_evidence,
    first_index_at_or_after,
    segments,
    summarize,
    summarize_sequences,
    ttcc,
)

A, B, C = "to-line", "to-wall", "to-groups"


def test_accuracy():
    assert accuracy([0, 1, 2, 2], [0, 1, 1, 2]) == 0.75
    assert math.isnan(accuracy([], []))
    with pytest.raises(ValueError, match="length"):
        accuracy([0, 1], [0])


@pytest.mark.parametrize(
    "y, expected",
    [
        ([], []),
        ([A], [(0, 1)]),
        ([A, A, B, B, B, A], [(0, 2), (2, 5), (5, 6)]),
        ([0, 1, 2], [(0, 1), (1, 2), (2, 3)]),
    ],
)
def test_segments(y, expected):
    assert segments(y) == expected


# Each case: one change segment [4, 10) of label B after a 4-long segment of A predicted right.
TTCC_CASES = {
    "immediate": ([B] * 6, 0, False),
    "late": ([A, A, A, B, B, B], 3, False),
    "never correct": ([A] * 6, 6, True),
    "correct then lost at the end": ([B, B, B, B, B, C], 6, True),
    "flicker resets": ([A, B, B, A, B, B], 4, False),
    "correct only at the last": ([C, C, C, C, C, B], 5, False),
}


@pytest.mark.parametrize("case", list(TTCC_CASES))
def test_ttcc_table(case):
    pred_tail, expected, never = TTCC_CASES[case]
    y_true = [A] * 4 + [B] * 6
    y_pred = [A] * 4 + pred_tail
    first, second = ttcc(y_true, y_pred)
    assert (first.ttcc_obs, first.never_correct, first.is_change) == (0, False, False)
    assert (second.start, second.end, second.label) == (4, 10, B)
    assert (second.ttcc_obs, second.never_correct, second.is_change) == (expected, never, True)


def test_segment_bounds_split_consecutive_goals_with_the_same_label():
    y_true = [A] * 3 + [A] * 3
    y_pred = [B, A, A, B, B, A]
    merged = ttcc(y_true, y_pred)
    split = ttcc(y_true, y_pred, segment_bounds=[(0, 3), (3, 6)])
    assert [s.ttcc_obs for s in merged] == [5]
    assert [s.ttcc_obs for s in split] == [1, 2]
    with pytest.raises(ValueError, match="bounds"):
        ttcc(y_true, y_pred, segment_bounds=[(0, 4), (3, 6)])


def test_earliest_evidence_bound():
    y = [A] * 4 + [B] * 6 + [C] * 3
    assert earliest_evidence(y, [1, 7, None]) == [1, 3, 3]
    assert earliest_evidence(y, [-1, 2, 20]) == [4, 0, 3]  # clipped to [0, length]
    with pytest.raises(ValueError, match="segments"):
        earliest_evidence(y, [1, 2])


def test_first_index_at_or_after():
    assert first_index_at_or_after([0.0, 0.5, 1.0, 1.5], [0.0, 0.7, 1.5, 9.0]) == [0, 2, 3, 4]


def test_summarize_counts_first_segment_and_reports_change_segments_alone():
    y_true = [A] * 4 + [B] * 6 + [C] * 4
    y_pred = [B, A, A, A] + [A, A, B, B, B, B] + [B] * 4
    s = summarize(y_true, y_pred, rate_hz=2.0, first_move_index=[0, 5, 11])
    assert s["accuracy"] == pytest.approx(7 / 14)
    assert s["n_segments"] == 3 and s["n_segments_change"] == 2
    assert s["mean_ttcc_obs"] == pytest.approx((1 + 2 + 4) / 3)
    assert s["mean_ttcc_s"] == pytest.approx(s["mean_ttcc_obs"] / 2.0)
    assert s["mean_ttcc_obs_change"] == pytest.approx(3.0)
    assert s["n_never_correct"] == 1 and s["n_never_correct_change"] == 1
    assert s["mean_ttcc_correct_obs"] == pytest.approx(1.5)
    assert s["mean_bound_obs"] == pytest.approx((0 + 1 + 1) / 3)
    assert s["mean_bound_s_change"] == pytest.approx(0.5)
    json.dumps(s)  # JSON-able


def test_summarize_sequences_pools_segments():
    one = summarize([A, B], [A, B], rate_hz=1.0)
    pooled = summarize_sequences([[A, B], [C, C, A]], [[A, B], [A, C, A]], rate_hz=1.0)
    assert one["mean_ttcc_obs"] == 0.0
    assert pooled["n_segments"] == 4 and pooled["n_segments_change"] == 2
    assert pooled["mean_ttcc_obs"] == pytest.approx(0.25)
    assert pooled["accuracy"] == pytest.approx(4 / 5)


def test_summarize_empty_means_are_none():
    s = summarize([A, A], [A, A], rate_hz=2.0)
    assert s["n_segments_change"] == 0 and s["mean_ttcc_obs_change"] is None
