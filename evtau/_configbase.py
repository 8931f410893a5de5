"""Typed, validated configuration sections and their TOML loader.

Every section is a frozen dataclass whose fields are declared with :func:`param`, which carries the
field's meaning, unit and allowed range. :func:`build` turns a nested dict (from TOML files and
command-line overrides) into those dataclasses, rejecting unknown keys, wrong types and
out-of-range values with a :class:`ConfigError` that names the source (file or flag), the key, the
value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "Section", "param", "build", "merge", "parse_override", "load_toml"]


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    The message always says where the value came from (a file path or a ``--set`` flag), the dotted
    key, the offending value and what would be accepted.
    """


def param(
    default: Any,
    doc: str,
    *,
    unit: str = "",
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    kernel: str = "",
    squared: bool = False,
) -> Any:
    """Declare a configuration field with its documentation and allowed range.

    ``kernel`` names the slot the value fills in a compiled kernel's parameter vector (the line
    tracker's: evtau/tracking/layout.py), in the kernel's units (ms → µs, deg → rad), squared
    when ``squared``."""
    meta = {"doc": doc, "unit": unit, "ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices}
    if kernel:
        meta |= {"kernel": kernel, "squared": squared}
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    if meta.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo = "[" + str(meta["ge"]) if meta.get("ge") is not None else None
    lo = "(" + str(meta["gt"]) if meta.get("gt") is not None else lo
    hi = str(meta["le"]) + "]" if meta.get("le") is not None else None
    hi = str(meta["lt"]) + ")" if meta.get("lt") is not None else hi
    if lo is None and hi is None:
        return "any value"
    return f"{lo or '(-inf'}, {hi or 'inf)'}"


def _in_range(value: float, meta: Mapping[str, Any]) -> bool:
    if not math.isfinite(value):
        return False
    if meta.get("ge") is not None and not value >= meta["ge"]:
        return False
    if meta.get("gt") is not None and not value > meta["gt"]:
        return False
    if meta.get("le") is not None and not value <= meta["le"]:
        return False
    return not (meta.get("lt") is not None and not value < meta["lt"])


class Section:
    """Base of configuration sections: validates ranges after construction.

    Subclasses are ``@dataclass(frozen=True)``; cross-field rules go in :meth:`check`, which raises
    ``ConfigError`` naming the key (the loader prefixes the source).
    """

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            meta = f.metadata
            if not meta:
                continue
            if meta.get("choices") is not None and value not in meta["choices"]:
                raise ConfigError(
                    f"{f.name} = {value!r} is not allowed; allowed {_range_text(meta)}"
                )
            values = value if isinstance(value, tuple) else (value,)
            for v in values:
                if isinstance(v, int | float) and not isinstance(v, bool):
                    if not _in_range(float(v), meta):
                        raise ConfigError(
                            f"{f.name} = {value!r} is out of range; allowed {_range_text(meta)}"
                        )
        self.check()

    def check(self) -> None:
        """Cross-field validation; override in sections that need it."""


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning syntax errors into a ConfigError naming the file and line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: configuration file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read configuration file: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=VALUE`` (VALUE in TOML syntax; bare words are strings)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=VALUE")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: expected section.key=VALUE")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def merge(
    base: dict[str, Any],
    overlay: Mapping[str, Any],
    sources: dict[str, str],
    source: str,
    prefix: str = "",
) -> dict[str, Any]:
    """Deep-merge ``overlay`` into a copy of ``base``, recording in ``sources`` where each key came from."""
    out = dict(base)
    for key, value in overlay.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(dict(out[key]), value, sources, source, dotted + ".")
        else:
            out[key] = value
            sources[dotted] = source
    return out


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against the annotation ``tp`` and convert lists to tuples."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        for alt in typing.get_args(tp):
            try:
                return _coerce(value, alt, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where} = {value!r}: expected {tp}")
    if tp is type(None):
        if value is not None:
            raise ConfigError(f"{where} = {value!r}: expected nothing")
        return None
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} = {value!r}: expected a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} = {value!r}: expected a list of {len(args)} items")
        return tuple(
            _coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} = {value!r}: expected a number")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
        return value
    raise ConfigError(f"{where}: unsupported type {_type_name(tp)}")


def _nested_home(cls: type, hints: Mapping[str, Any], key: str) -> str:
    """Where ``key`` lives in one of ``cls``'s nested sections ("frames.innovation_gate"), or ""."""
    for f in dataclasses.fields(cls):
        sub = hints[f.name]
        if dataclasses.is_dataclass(sub) and key in {g.name for g in dataclasses.fields(sub)}:
            return f"{f.name}.{key}"
    return ""


def build(cls: type, data: Mapping[str, Any], sources: Mapping[str, str], prefix: str = "") -> Any:
    """Build the dataclass ``cls`` from ``data``, validating keys, types and ranges.

    ``sources`` maps dotted keys to the file or flag they came from, for error messages.
    """

    def source_of(dotted: str) -> str:
        probe = dotted
        while probe:
            if probe in sources:
                return sources[probe]
            probe = probe.rpartition(".")[0]
        return sources.get("", "configuration")

    if not isinstance(data, Mapping):
        raise ConfigError(f"{source_of(prefix.rstrip('.'))}: {prefix.rstrip('.')} must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            dotted = prefix + key
            known = ", ".join(sorted(fields))
            moved = _nested_home(cls, hints, key)
            hint = f" (it is {prefix}{moved} now: the keys are nested by concern)" if moved else ""
            raise ConfigError(
                f"{source_of(dotted)}: unknown key {dotted!r}{hint}; known keys: {known}"
            )
    kwargs: dict[str, Any] = {}
    for name in fields:
        if name not in data:
            continue
        dotted = prefix + name
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = build(tp, data[name], sources, dotted + ".")
        else:
            try:
                kwargs[name] = _coerce(data[name], tp, dotted)
            except ConfigError as exc:
                raise ConfigError(f"{source_of(dotted)}: {exc}") from None
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        msg = str(exc)
        key = msg.split(" ", 1)[0]
        dotted = prefix + key
        raise ConfigError(f"{source_of(dotted)}: {prefix}{msg}") from None


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, str]]:
    """(dotted key, allowed range, doc) for every field, for ``--help-config``."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            rows.extend(describe(tp, f"{prefix}{f.name}."))
        else:
            unit = f" [{f.metadata.get('unit')}]" if f.metadata.get("unit") else ""
            doc = f.metadata.get("doc", "") + unit
            rows.append((prefix + f.name, _range_text(f.metadata), doc))
    return rows
