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
