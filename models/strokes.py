"""One box's strokes joined into one move, so that the push-reading features see moves.

People push differently: one moves a box in one go, another in strokes with pauses long enough
for the push detector to end a push at each (a look around, a step to the box's other side, a
pull off the wall and then a push). Features that read the last pushes (f5-f7, the push gains)
would then take one box's strokes for several pushed boxes: "the last three pushed boxes" could
be one box three times, and a line or a cluster among the pushed boxes would never form.

A move is a run of consecutive finished pushes of one box with no other box's push between them:
it starts where and when the first stroke started and ends where and when the last one ended. A
push in progress of the latest move's box continues that move, which is then in progress again
rather than finished.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from pipeline.records import ActivePush, PushEvent, SceneSnapshot


def join_strokes(pushes: Sequence[PushEvent]) -> tuple[PushEvent, ...]:
    """Finished pushes (oldest first) -> finished moves (oldest first)."""
    moves: list[PushEvent] = []
    for push in pushes:
        _extend(moves, push)
    return tuple(moves)


def _extend(moves: list[PushEvent], push: PushEvent) -> None:
    if moves and moves[-1].track_id == push.track_id:
        moves[-1] = replace(moves[-1], t_end_ns=push.t_end_ns, end_xy_m=push.end_xy_m)
    else:
        moves.append(push)


def continue_move(
    moves: tuple[PushEvent, ...], active: Sequence[ActivePush]
) -> tuple[tuple[PushEvent, ...], tuple[ActivePush, ...]]:
    """(finished moves, active pushes) with an active push of the latest move's box turned into the
    move's continuation (its start the move's), and the move taken out of the finished ones."""
    active = tuple(active)
    if not moves or not active:
        return moves, active
    last = moves[-1]
    for k, push in enumerate(active):
        if push.track_id == last.track_id:
            joined = replace(push, t_start_ns=last.t_start_ns, start_xy_m=last.start_xy_m)
            return moves[:-1], (*active[:k], joined, *active[k + 1 :])
    return moves, active


class StrokeJoiner:
    """`step(snapshot)` -> the snapshot with moves for pushes (`join_strokes`, `continue_move`).

    Finished pushes only grow from one snapshot to the next, so the moves are extended by each
    step's new pushes; a list that does not extend the last one is joined afresh."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._pushes: tuple[PushEvent, ...] = ()
        self._moves: list[PushEvent] = []
        self._joined: tuple[PushEvent, ...] = ()

    def _finished_moves(self, pushes: tuple[PushEvent, ...]) -> tuple[PushEvent, ...]:
        # The same moves object while the pushes stay the same: the features' caches compare it.
        if pushes is self._pushes:
            return self._joined
        n = len(self._pushes)
        if pushes[:n] != self._pushes:
            self._moves, self._joined, n = [], (), 0
        if n < len(pushes):
            for push in pushes[n:]:
                _extend(self._moves, push)
            self._joined = tuple(self._moves)
        self._pushes = pushes
        return self._joined

    def step(self, snapshot: SceneSnapshot) -> SceneSnapshot:
        moves, active = continue_move(self._finished_moves(snapshot.pushes), snapshot.active)
        if len(moves) == len(snapshot.pushes):  # joining only ever shortens the list: nothing joined
            return snapshot
        return replace(snapshot, pushes=moves, active=active)
