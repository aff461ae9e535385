"""Holding the on-line belief from a goal's completion until the next push starts.

The E block says when the boxes complete a goal (`e_done_*`, set at the completion onset) and
whether a push has started since (`e_started`). A completion says that the goal is over, not which
goal comes next: until the person pushes a box there is no evidence of the next one. A filter
trained on people who start their next goal at once learns to leave the finished goal as soon as
it is complete; a person who lingers after finishing (looks the layout over, touches it up,
pauses) then sees the label leave their goal before it ends, and the whole goal counts as never
steadily correct. Holding the last reported belief while a completion stands with nothing pushed
since reads those people right. It costs in two ways: at a goal change, the time until the next
goal's first push is established (`e_started` is set once the box has moved `min_push_dist_m`), which
an observer beats only by a lucky guess; and a layout that completes a goal by accident in the middle
of another holds whatever the label was then, right or wrong, until the next push is established.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline.records import LABELS

DONE_NAMES: tuple[str, ...] = tuple(f"e_done_{label}" for label in LABELS)
STARTED_NAME = "e_started"


class CompletionHold:
    """`step(x, p, label)` -> (p, label) to report: the last reported pair while `x` says a goal was
    completed and nothing was pushed since, else the decoder's own. One instance per sequence."""

    def __init__(self, done_columns: Sequence[int], started_column: int) -> None:
        self.done_columns = tuple(done_columns)
        self.started_column = started_column
        self.reset()

    @classmethod
    def for_features(cls, names: Sequence[str]) -> CompletionHold | None:
        """The hold for a feature vector with these `names`; None when it has no E block to read."""
        try:
            return cls([names.index(n) for n in DONE_NAMES], names.index(STARTED_NAME))
        except ValueError:
            return None

    def reset(self) -> None:
        self._last: tuple[np.ndarray, int] | None = None

    def holds(self, x: np.ndarray) -> bool:
        """A goal stands completed in `x` (D,) and no push has started since."""
        return x[self.started_column] == 0.0 and any(x[c] > 0.0 for c in self.done_columns)

    def labels(self, labels: np.ndarray, X: np.ndarray, observed: np.ndarray | None = None) -> np.ndarray:
        """The labels `step` reports for a whole sequence: `labels` (T,) the decoder's, X (T, D) the
        features, `observed` (T,) bool (None: every row)."""
        out = np.array(labels, copy=True)
        for t in range(1, len(out)):
            if (observed is None or observed[t]) and self.holds(X[t]):
                out[t] = out[t - 1]
        return out

    def step(self, x: np.ndarray | None, p: np.ndarray, label: int) -> tuple[np.ndarray, int]:
        """One observation: `x` (D,) its features (None: not observed, nothing to hold by), `p` (M,)
        and `label` the decoder's belief and label for it."""
        if self._last is not None and x is not None and self.holds(x):
            return self._last
        self._last = (p, label)
        return self._last
