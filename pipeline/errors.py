"""The project's own error type: anything a user can cause (bad file, bad config, bad flag).

The CLI turns a `BoxIntentError` into a one-line message and a non-zero exit; any other
exception is a bug and keeps its traceback.
"""


class BoxIntentError(Exception):
    """A user-facing problem with input, configuration or environment."""

    exit_code: int = 2


class ConfigError(BoxIntentError):
    """A configuration key is unknown, of the wrong type or outside its allowed range."""


class InputError(BoxIntentError):
    """An input file is missing, unreadable or not what it claims to be."""
