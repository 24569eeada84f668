"""Strict, frozen configuration dataclasses built from plain dicts.

Every config in sim-eval is a frozen dataclass. `from_dict` builds one from a
mapping (parsed YAML/JSON), rejecting unknown keys and wrong types with a
`ConfigError` that names the field path, the bad value and what is allowed.
Unlike highway-env's flat config dict, nothing is silently merged or ignored.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Mapping, TypeVar, get_args, get_origin, get_type_hints

from envs.errors import InputError

T = TypeVar("T")

MAX_MAGNITUDE = 1e12   # no number in a config is larger in size: 1e308 is a typo or an attack, not a setting


class ConfigError(InputError):
    """A bad configuration value. `path` is like `scenarios[3].landmarks[1].color`."""

    def __init__(self, path: str, message: str, source: str | None = None):
        self.path = path
        self.message = message
        self.source = source
        super().__init__(self._text())

    def _text(self) -> str:
        where = f"{self.source}: " if self.source else ""
        return f"{where}{self.path or '<root>'}: {self.message}"

    def with_source(self, source: str) -> "ConfigError":
        return ConfigError(self.path, self.message, source)

    def prefixed(self, prefix: str) -> "ConfigError":
        path = f"{prefix}.{self.path}" if self.path and not self.path.startswith("[") else f"{prefix}{self.path}"
        return ConfigError(path, self.message, self.source)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, path: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, path)
            except ConfigError as exc:
                errors.append(exc)
        if errors:
            raise errors[0]
        raise ConfigError(path, f"bad value {value!r}")
    if origin is typing.Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(path, f"{value!r} is not allowed; allowed: {', '.join(map(str, allowed))}")
        return value
    if origin in (tuple,):
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(path, f"expected {len(args)} items, got {len(value)} ({value!r})")
        return tuple(_convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (dict, Mapping, typing.Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"expected a mapping, got {value!r}")
        args = get_args(tp) or (str, Any)
        return {
            _convert(k, args[0], path): _convert(v, args[1], f"{path}.{k}") for k, v in value.items()
        }
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer() and abs(value) <= MAX_MAGNITUDE:
                return int(value)
            raise ConfigError(path, f"expected an integer, got {value!r}")
        if abs(value) > MAX_MAGNITUDE:
            raise ConfigError(path, f"{value!r} is out of range; allowed: -{MAX_MAGNITUDE:g} to {MAX_MAGNITUDE:g}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(path, f"expected a finite number, got {value!r}")
        if abs(value) > MAX_MAGNITUDE:
            raise ConfigError(path, f"{value:g} is out of range; allowed: -{MAX_MAGNITUDE:g} to {MAX_MAGNITUDE:g}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"expected a string, got {value!r}")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(path, f"expected {_type_name(tp)}, got {value!r}")
    return value


def from_dict(cls: type[T], data: Any, path: str = "") -> T:
    """Build dataclass `cls` from a mapping; unknown keys and bad types are errors.

    After construction, a dataclass may define `_validate(self, path)` raising
    ConfigError for range checks.
    """
    if isinstance(data, cls):
        return data
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(path, f"expected a mapping for {cls.__name__}, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(
            _join(path, str(unknown[0])),
            f"unknown field; allowed: {', '.join(fields)}",
        )
    hints = get_type_hints(cls)
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], _join(path, name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(_join(path, name), "missing required field")
    obj = cls(**kwargs)
    check = getattr(obj, "_validate", None)
    if check is not None:
        check(path)
    return obj


def to_dict(obj: Any) -> Any:
    """Plain-data view of a config dataclass (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def check_range(path: str, name: str, value: float | int | None, lo: float, hi: float) -> None:
    """Raise ConfigError unless lo <= value <= hi (None passes)."""
    if value is None:
        return
    if not (lo <= value <= hi):
        raise ConfigError(_join(path, name), f"{value!r} is out of range; allowed: {lo} to {hi}")


def at(path: str, name: str) -> str:
    """Join a field path and a child name: at('scenarios[3]', 'landmarks[1]')."""
    return f"{path}.{name}" if path else name
