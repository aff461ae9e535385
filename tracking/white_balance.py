"""White balance on the floor: per-channel gains that make the arena floor read grey.

The colour classes' hue ranges are set for neutral light. Under a tinted light (fluorescent
green, tungsten orange) every pixel shifts the same way, and a faintly coloured floor can drift
into a class's gate while the boxes drift toward the gate's edge. The floor is the one large
surface whose colour is known to be near neutral (grey or beige, unsaturated), so its median
colour measures the cast: dividing each channel by it (keeping the floor's mean level) undoes
the cast for the boxes as well. A beige floor under neutral light is turned grey as well; that
shifts a box's hue by a few degrees at most, well inside the classes' margins.
"""

from __future__ import annotations

import cv2
import numpy as np

# Gains this close to 1 change no pixel by more than a grey level or two: no balance is applied.
NEUTRAL_TOLERANCE = 0.01
# A floor darker than this mean level (0-255) says nothing reliable about the light's colour.
MIN_FLOOR_LEVEL = 20.0
# Frames a detector waits for a lit floor (a video may fade in) before it gives up balancing.
BALANCE_MAX_FRAMES = 50


def floor_gains(floor_bgr: np.ndarray, *, max_gain: float) -> np.ndarray | None:
    """(3,) B, G, R gains that map the floor colour `floor_bgr` (3,) to a grey of the same mean
    level, each limited to [1 / max_gain, max_gain]; None when no balance is needed or possible."""
    floor = np.asarray(floor_bgr, dtype=np.float64).reshape(3)
    level = float(floor.mean())
    if not np.all(np.isfinite(floor)) or level < MIN_FLOOR_LEVEL or floor.min() <= 0.0:
        return None
    gains = np.clip(level / floor, 1.0 / max_gain, max_gain)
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
