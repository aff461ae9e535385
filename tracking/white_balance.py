"""White balance on the floor: per-channel gains that bring a tinted floor back to grey or beige.

The colour classes' hue ranges are set for white light. Under a tinted light (fluorescent green,
tungsten orange) every pixel shifts the same way: the floor can drift into a class's gate while
the boxes drift toward the gates' edges. The floor is the one large surface whose colour is known
in advance, grey or beige and unsaturated, so its median colour measures the cast.

A beige floor under white light must be left alone: turning it grey would move every box by the
inverse of beige (a box at the edge of its hue range, of low saturation, would leave its class).
So the floors taken as white-lit form a family, grey to a beige of hue `floor_hue_deg` and
saturation up to `floor_max_saturation`: in RGB normalised by its mean, the segment from grey to
that beige. A floor off it is moved, at its own mean level, to the nearest point of the segment,
and the per-channel ratios of that move are the gains: a grey floor under green light goes back
to grey, a grey or beige one under a tungsten lamp to the most saturated beige (the part of the
cast a beige floor could explain stays), and a floor of the family is not changed.
"""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

# Gains this close to 1 (the floor within a few percent of the family) are the floor's own
# variation, not a light: no balance is applied.
NEUTRAL_TOLERANCE = 0.05
# A floor darker than this mean level (0-255) says little about the light's colour: whole grey
# levels alone are 2-3 % of it (a video fading in is measured once it is brighter).
MIN_FLOOR_LEVEL = 40.0


def gains_limited(gains_bgr: tuple[float, float, float], *, max_gain: float) -> bool:
    """Whether a gain sits at its limit, so that part of the tint remains."""
    return any(g >= max_gain * (1 - 1e-9) or g <= (1 + 1e-9) / max_gain for g in gains_bgr)


def floor_gains(
    floor_bgr: np.ndarray, *, max_gain: float, floor_hue_deg: float, floor_max_saturation: float
) -> np.ndarray | None:
    """(3,) B, G, R gains that move the floor colour `floor_bgr` (3,) to the nearest white-lit floor
    colour of the same mean level (grey to the beige of `floor_hue_deg`, `floor_max_saturation`),
    each limited to [1 / max_gain, max_gain]; None when no balance is needed or possible."""
    floor = np.asarray(floor_bgr, dtype=np.float64).reshape(3)
    level = float(floor.mean())
    if not np.all(np.isfinite(floor)) or level < MIN_FLOOR_LEVEL or floor.min() <= 0.0:
        return None
    r, g, b = colorsys.hsv_to_rgb((floor_hue_deg % 360.0) / 360.0, floor_max_saturation, 1.0)
    beige = np.array([b, g, r])
    towards_beige = beige / beige.mean() - 1.0  # the segment's direction from grey, mean 1 units
    off_grey = floor / level - 1.0
    span = float(towards_beige @ towards_beige)
    t = 0.0 if span == 0.0 else min(1.0, max(0.0, float(off_grey @ towards_beige) / span))
    target = 1.0 + t * towards_beige
    gains = np.clip(target / (floor / level), 1.0 / max_gain, max_gain)
    if np.max(np.abs(gains - 1.0)) < NEUTRAL_TOLERANCE:
        return None
    return gains


def balance(image_bgr: np.ndarray, gains_bgr: np.ndarray) -> np.ndarray:
    """(H,W,3) uint8 BGR image with channel c scaled by gains_bgr[c], rounded and clipped to 0-255.
    A diagonal colour transform: a few times cheaper than a three-channel lookup table in OpenCV."""
    return cv2.transform(image_bgr, np.diag(np.asarray(gains_bgr, dtype=np.float64)))


def floor_median_bgr(image_bgr: np.ndarray, floor_mask: np.ndarray) -> np.ndarray | None:
    """(3,) per-channel median of the pixels of `image_bgr` (H,W,3) where `floor_mask` (H,W) is
    nonzero; None when the mask is empty. Boxes and the person cover a small part of the floor,
    so the median is the floor's own colour."""
    pixels = image_bgr[floor_mask != 0]
    if pixels.shape[0] == 0:
        return None
    return np.median(pixels, axis=0)
