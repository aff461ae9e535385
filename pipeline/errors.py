"""The project's own error type: anything a user can cause (bad file, bad config, bad flag).

The CLI turns a `BoxIntentError` into a one-line message and a non-zero exit; any other
exception is a bug and keeps its traceback.
"""

from pathlib import Path


class BoxIntentError(Exception):
    """A user-facing problem with input, configuration or environment."""

    exit_code: int = 2


class ConfigError(BoxIntentError):
    """A configuration key is unknown, of the wrong type or outside its allowed range."""


class InputError(BoxIntentError):
    """An input file is missing, unreadable or not what it claims to be."""


def refuse_special_file(path: Path, expected: str, error: type[BoxIntentError] = InputError) -> None:
    """`error` when `path` exists but is neither a regular file nor a folder: a named pipe or a
    device, which reading would block on (a pipe waits for a writer) or never finish."""
    path = Path(path)
    if path.exists() and not path.is_file() and not path.is_dir():
        raise error(f"{path}: not a regular file (a pipe or device), expected {expected}")
