"""Where the centre of a partly hidden box can be, from what shows of it.

A box is a square of known side. Whatever hides part of it, the square must hold the part in
view: at an angle theta, a square of side s holds the visible hull when the hull spans at most
s along both of the square's axes, and its centre then lies in a rectangle, along each axis
between (hull's far end - s/2) and (hull's near end + s/2). The union of these rectangles over
the angles that admit one is every centre the view allows. The visible part's centroid lies off
the box's centre, toward the part in view, by up to half a side; the union holds the true centre
wherever the cover lies.

Which of the allowed centres to take: the one nearest to where the box was last measured, the
least motion the view allows. A box at rest that the person stands over or walks across stays
where it was while the cover and the centroid move; a box pushed with the person behind it is
measured at its trailing end, where its centre is. Angles are tried in `ANGLE_STEPS` steps over
a quarter turn (a square looks the same a quarter turn on); the detector's extent carries
1.5 work pixels of slack beyond the root of a box's area for the steps and for blur (the extent
is then 1.07-1.11 box sides at the detector's work scale, 10-20 pixels a side)."""

from __future__ import annotations

import math

import numpy as np

from pipeline.records import PartialView

ANGLE_STEPS = 24  # 3.75 degree steps: a whole box off the nearest step by <= 1.9 degrees spans <= 1.034 sides

_THETA = np.arange(ANGLE_STEPS) * (0.5 * math.pi / ANGLE_STEPS)
# (2, 2A): each angle's first axis, then each angle's second axis (one product projects on both).
_AXES = np.hstack((np.vstack((np.cos(_THETA), np.sin(_THETA))), np.vstack((-np.sin(_THETA), np.cos(_THETA)))))
_U, _V = _AXES[:, :ANGLE_STEPS], _AXES[:, ANGLE_STEPS:]


def nearest_centre(view: PartialView, ref_xy_m: tuple[float, float]) -> tuple[float, float] | None:
    """The centre of a square holding `view` nearest to `ref_xy_m` (itself when allowed), or None
    when no square of the view's extent holds it at any angle (the blob is not one box)."""
    # The ufuncs themselves rather than the array methods and np.clip: a few microseconds of Python
    # wrapper each, on arrays of 48 values (called for every partial view of every frame).
    proj = np.array(view.hull_m, dtype=np.float64).reshape(-1, 2) @ _AXES  # (K, 2A)
    lo, hi = np.minimum.reduce(proj, axis=0), np.maximum.reduce(proj, axis=0)
    half = 0.5 * view.max_extent_m
    span = hi - lo
    fits = np.maximum(span[:ANGLE_STEPS], span[ANGLE_STEPS:]) <= 2.0 * half
    if not np.logical_or.reduce(fits):
        return None
    ref = np.array(ref_xy_m, dtype=np.float64) @ _AXES  # (2A,)
    # Along each axis the centre lies within [far end - half, near end + half], in order where it fits
    # (np.clip's own operation: the lower bound first, then the upper one).
    centre = np.minimum(np.maximum(ref, hi - half), lo + half)
    gap = centre - ref
    d2 = gap * gap
    d2 = np.where(fits, d2[:ANGLE_STEPS] + d2[ANGLE_STEPS:], np.inf)
    a = int(np.argmin(d2))
    cu, cv = centre[a], centre[a + ANGLE_STEPS]
    return (float(cu * _U[0, a] + cv * _V[0, a]), float(cu * _U[1, a] + cv * _V[1, a]))
