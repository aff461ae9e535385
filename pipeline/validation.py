"""Range checks shared by the stages' parameter dataclasses; errors name the TOML key."""

from __future__ import annotations

import math

from pipeline.errors import ConfigError


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def check_range(section: str, key: str, value: float, lo: float, hi: float) -> None:
    """ConfigError unless `value` is a finite number in [lo, hi]."""
    if not (_is_number(value) and lo <= value <= hi):
        raise ConfigError(f"{section}.{key} = {value!r} is outside the allowed range [{lo}, {hi}]")


def check_positive(section: str, key: str, value: float) -> None:
    """ConfigError unless `value` is a finite number > 0."""
    if not (_is_number(value) and value > 0):
        raise ConfigError(f"{section}.{key} must be a finite number > 0, got {value!r}")


def check_at_most_s(section: str, params: object, bounds_s: dict[str, float]) -> None:
    """ConfigError naming the first key of `bounds_s` (key -> the most seconds allowed) whose value
    in `params` lies above its bound. Values are checked to be numbers before."""
    for key, most_s in bounds_s.items():
        value = getattr(params, key)
        if value > most_s:
            raise ConfigError(f"{section}.{key} = {value!r} is above the allowed {most_s:g} s")
