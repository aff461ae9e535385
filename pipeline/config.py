"""One TOML file, one section per stage: the stages' parameter dataclasses serialised.

    [arena]      tracking.arena.ArenaParams
    [detection]  tracking.detection.DetectionParams   (colour classes as [[detection.colors]])
    [tracking]   tracking.box_tracker.TrackerParams
    [push]       tracking.push_detection.PushParams
    [features]   models.features.FeatureParams
    [intent]     pipeline.config.IntentParams

Loading checks every key and type against the dataclass and lets each dataclass validate its
own ranges; any problem is a `ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import re
import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

from pipeline.errors import ConfigError, refuse_special_file

ONLINE_METHODS = ("filter", "prefix-viterbi")


@dataclass(frozen=True, slots=True)
class IntentParams:
    """How the on-line intent decoder runs."""

    online_method: str = "filter"  # forward filtering p(y_t | x_1..t), or the study's prefix Viterbi
    hold_after_completion: bool = True  # keep the belief from a goal's completion until a push starts after it

    def __post_init__(self) -> None:
        if self.online_method not in ONLINE_METHODS:
            raise ConfigError(f"intent.online_method must be one of {ONLINE_METHODS}, got {self.online_method!r}")
        if not isinstance(self.hold_after_completion, bool):
            raise ConfigError(
                f"intent.hold_after_completion must be true or false, got {self.hold_after_completion!r}"
            )


SECTIONS: dict[str, str] = {
    "arena": "tracking.arena:ArenaParams",
    "detection": "tracking.detection:DetectionParams",
    "tracking": "tracking.box_tracker:TrackerParams",
    "push": "tracking.push_detection:PushParams",
    "features": "models.features:FeatureParams",
    "intent": "pipeline.config:IntentParams",
}


def section_type(name: str) -> type:
    module, _, cls = SECTIONS[name].partition(":")
    return getattr(importlib.import_module(module), cls)


@dataclass(frozen=True)
class PipelineConfig:
    """The full effective configuration: one parameters object per stage."""

    arena: Any
    detection: Any
    tracking: Any
    push: Any
    features: Any
    intent: IntentParams

    def __post_init__(self) -> None:
        _check_counted_colors(self.tracking, self.detection)

    @classmethod
    def defaults(cls) -> PipelineConfig:
        return cls(**{name: section_type(name)() for name in SECTIONS})

    def to_dict(self) -> dict[str, dict]:
        return {name: to_plain(getattr(self, name)) for name in SECTIONS}

    def replace(self, **sections: Any) -> PipelineConfig:
        return dataclasses.replace(self, **sections)


def _check_counted_colors(tracking: Any, detection: Any) -> None:
    """ConfigError naming a tracking.counts_per_color key that is no colour class of [detection]:
    the detector reports only its classes' names, so such a count would follow no box at all."""
    counts = getattr(tracking, "counts_per_color", None)
    if not counts:
        return
    names = [c.name for c in detection.colors]
    for color in counts:
        if color not in names:
            raise ConfigError(
                f"tracking.counts_per_color.{color} names no colour of detection.colors "
                f"(the colours are {', '.join(names)})"
            )


# --- dataclass <-> plain data --------------------------------------------------------------------


def to_plain(value: Any) -> Any:
    """Dataclasses -> dicts, tuples -> lists, recursively (TOML/JSON-ready)."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, tuple | list):
        return [to_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    return value


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{key}: {value!r} fits none of {_type_name(tp)}")
    if typing.get_origin(tp) is typing.Literal:
        if value not in args:
            raise ConfigError(f"{key} must be one of {list(args)}, got {value!r}")
        return value
    if is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, got {type(value).__name__}")
        return from_plain(tp, value, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key} must be an array, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ConfigError(f"{key} must have {len(args)} elements, got {len(value)}")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, got {type(value).__name__}")
        kt, vt = args or (str, Any)
        return {_convert(k, kt, key): _convert(v, vt, f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {_as_toml(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {_as_toml(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {_as_toml(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{key} must be finite, got {_as_toml(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {_as_toml(value)}")
        return value
    return value


def _as_toml(value: Any) -> str:
    """A value as a TOML file spells it (true, "2", inf), for messages about it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, float) and math.isinf(value):
        return f"{'-' if value < 0 else ''}inf (so reads a number too large to hold, e.g. 1e400)"
    return repr(value)


def from_plain(cls: type, data: dict, where: str) -> Any:
    """Build dataclass `cls` from a dict, checking keys and types; `where` prefixes error keys."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown key {where}.{unknown[0]} (allowed: {', '.join(sorted(names))})")
    required = [f.name for f in fields(cls) if f.init and f.default is MISSING and f.default_factory is MISSING]
    missing = [name for name in required if name not in data]
    if missing:
        raise ConfigError(f"{where}: missing key {where}.{missing[0]}")
    kwargs = {k: _convert(v, hints[k], f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        msg = str(exc)
        # A table of an array names itself (detection.colors[red]) better than by its index.
        stem = where.split("[")[0]
        raise ConfigError(msg if msg.startswith(stem) else f"{where}: {msg}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def config_from_dict(data: dict) -> PipelineConfig:
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        name = unknown[0]
        if not isinstance(data[name], dict):
            # `foo = 1` above every [section] header: a key, not a section.
            raise ConfigError(
                f"{name}: a key outside any section; every setting belongs to a section "
                f"({', '.join(f'[{s}]' for s in SECTIONS)})"
            )
        raise ConfigError(f"unknown section [{name}] (allowed: {', '.join(SECTIONS)})")
    sections = {}
    for name in SECTIONS:
        raw = data.get(name, {})
        if not isinstance(raw, dict):
            raise ConfigError(f"[{name}] must be a table")
        sections[name] = from_plain(section_type(name), raw, name)
    return PipelineConfig(**sections)


def load_config(path: Path | None) -> PipelineConfig:
    """Defaults when `path` is None; otherwise the TOML file over the defaults."""
    if path is None:
        return PipelineConfig.defaults()
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, expected a TOML config file")
    refuse_special_file(path, "a TOML config file", ConfigError)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return config_from_dict(data)


# --- TOML writing --------------------------------------------------------------------------------


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _doc_lines(obj: Any) -> list[str]:
    """The first paragraph of the class docstring, its lines as written (a sentence may span them)."""
    lines = (type(obj).__doc__ or "").strip().splitlines()
    # dataclasses without a docstring get their signature as __doc__: not worth printing.
    if not lines or lines[0].startswith(type(obj).__name__ + "("):
        return []
    paragraph = []
    for line in lines:
        if not line.strip():
            break
        paragraph.append(line.strip())
    return paragraph


def field_comments(cls: type) -> dict[str, str]:
    """Trailing `# comments` on a dataclass's field lines, which document each key in the TOML."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    for line in source.splitlines():
        m = re.match(r"^\s+(\w+)\s*:[^#]*#\s*(.+)$", line)
        if m and m.group(1) not in out:
            out[m.group(1)] = m.group(2).strip()
    return out


def section_to_toml(name: str, params: Any) -> str:
    """One `[name]` section; nested dataclass lists become `[[name.key]]` tables. None values are omitted
    (TOML has no null), which loads back as the field's default."""
    lines = []
    lines += [f"# {line}" for line in _doc_lines(params)]
    lines.append(f"[{name}]")
    tables: list[str] = []
    comments = field_comments(type(params))
    for f in fields(params):
        value = getattr(params, f.name)
        help_text = (f.metadata.get("help") if f.metadata else None) or comments.get(f.name)
        if isinstance(value, tuple) and value and all(is_dataclass(v) for v in value):
            for item in value:
                tables.append(f"\n[[{name}.{f.name}]]")
                for k, v in to_plain(item).items():
                    if v is not None:
                        tables.append(f"{k} = {_toml_value(v)}")
            continue
        plain = to_plain(value)
        if plain is None:
            lines.append(f"# {f.name} = (unset)" + (f"  # {help_text}" if help_text else ""))
            continue
        line = f"{f.name} = {_toml_value(plain)}"
        if help_text:
            line += f"  # {help_text}"
        lines.append(line)
    return "\n".join(lines + tables) + "\n"


def config_to_toml(config: PipelineConfig) -> str:
    header = (
        "# boxintent configuration: one section per pipeline stage.\n"
        "# Units are in the key names: _m metres, _px pixels, _s seconds, _mps metres per second,\n"
        "# _deg degrees, _hz per second, _r arena radii, _sides box sides, _frac a fraction, _frames video\n"
        "# frames; a section's comment says where it measures otherwise ([arena]: frame heights and the\n"
        "# candidate circle's radius). Any key left out keeps its default.\n"
    )
    return header + "\n" + "\n".join(section_to_toml(name, getattr(config, name)) for name in SECTIONS)
