"""Configuration machinery (imported by every layer): typed frozen dataclasses, strict dict/TOML round trip,
declared bounds and dotted command-line overrides.

A component declares its config as a frozen, keyword-only dataclass whose fields carry bounds through
:func:`param`::

    @dataclass(frozen=True, kw_only=True)
    class PlaneConfig:
        distance_min_m: float = param(0.4, low=0.05, high=5.0, doc="nearest plane distance")

Validation happens in ``__post_init__`` of :class:`Validated` (a mixin) so an invalid config cannot exist.
Errors are :class:`ConfigError` and always name the dotted key and the allowed range or type.
"""

from __future__ import annotations

import functools
import logging
import math
import re
import tomllib
import types
import typing
from dataclasses import MISSING, field, fields, is_dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar, get_args, get_origin, get_type_hints

import tomli_w

T = TypeVar("T")
log = logging.getLogger(__name__)
_WARNED_RETIRED: set[str] = set()


class ConfigError(ValueError):
    """An invalid configuration value, key or file. The message names the dotted key."""


def param(
    default: Any = MISSING,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    doc: str = "",
    default_factory: Any = MISSING,
) -> Any:
    """A dataclass field with declared bounds and documentation.

    Args:
        default: default value (immutable types only; use ``default_factory`` for nested configs).
        low, high: inclusive bounds (exclusive when ``low_open``/``high_open``); for tuples each element is checked.
        doc: one line shown by ``pursuit config --help``-style listings and in error messages.
    """
    meta = {"low": low, "high": high, "low_open": low_open, "high_open": high_open, "doc": doc}
    if default_factory is not MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


def _range_text(meta: dict) -> str:
    low, high = meta.get("low"), meta.get("high")
    left = "(" if meta.get("low_open") else "["
    right = ")" if meta.get("high_open") else "]"
    return f"{left}{'-inf' if low is None else low}, {'inf' if high is None else high}{right}"


def _check_bounds(key: str, value: Any, meta: dict) -> None:
    low, high = meta.get("low"), meta.get("high")
    if low is None and high is None:
        return
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, (int, float)):
            continue
        bad_low = low is not None and (v <= low if meta.get("low_open") else v < low)
        bad_high = high is not None and (v >= high if meta.get("high_open") else v > high)
        if bad_low or bad_high:
            raise ConfigError(f"{key} = {value!r} is out of range; allowed {_range_text(meta)}")


class Validated:
    """Mixin for config dataclasses: checks every field's type and bounds after construction.

    Subclasses may define ``_check(self)`` for cross-field rules; raise :class:`ConfigError` there, and
    ``RETIRED: ClassVar[dict[str, str]]``, settings that no longer exist with the reason: saved configs that still
    hold one load with a warning (the key did nothing), and ``--set`` on one is an error that gives the reason.
    """

    RETIRED: ClassVar[dict[str, str]] = {}

    def __post_init__(self) -> None:
        hints = _type_hints(type(self))
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            _check_type(f.name, value, hints[f.name])
            _check_bounds(f.name, value, dict(f.metadata))
        check = getattr(self, "_check", None)
        if check is not None:
            check()


def _type_name(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    return getattr(tp, "__name__", str(tp))


def _check_type(key: str, value: Any, tp: Any) -> None:
    origin = get_origin(tp)
    if tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok and not math.isfinite(value):  # NaN passes every comparison, so it would slip through the bounds
            raise ConfigError(f"{key} = {value!r} must be a finite number")
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif origin is Literal:
        ok = value in get_args(tp)
    elif origin is tuple:
        args = get_args(tp)
        ok = isinstance(value, tuple)
        if ok:
            elem = args[0]
            for v in value:
                _check_type(key, v, elem)
            if len(args) > 1 and args[1] is not Ellipsis and len(value) != len(args):
                raise ConfigError(f"{key} must have {len(args)} elements, got {len(value)}")
    elif origin in (typing.Union, types.UnionType):
        ok = any(_is_instance(value, a) for a in get_args(tp))
    elif is_dataclass(tp):
        ok = isinstance(value, tp)
    else:
        ok = isinstance(value, tp)
    if not ok:
        raise ConfigError(f"{key} = {value!r} has the wrong type; expected {_type_name(tp)}")


def _is_instance(value: Any, tp: Any) -> bool:
    try:
        _check_type("", value, tp)
        return True
    except ConfigError:
        return False


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain nested dict of a config dataclass (tuples become lists; TOML-safe: no None)."""
    out: dict[str, Any] = {}
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def differing_keys(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two :func:`to_dict` trees (missing on one side counts), sorted."""
    keys = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            keys += differing_keys(va, vb, f"{prefix}{k}.")
        elif va != vb:
            keys.append(f"{prefix}{k}")
    return keys


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Convert TOML/CLI data to the declared field type, strictly (no silent truncation)."""
    origin = get_origin(tp)
    if is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table of settings, got {value!r}")
        return from_dict(tp, value, prefix=key + ".")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} = {value!r} has the wrong type; expected a list")
        elem = get_args(tp)[0]
        return tuple(_coerce(key, v, elem) for v in value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build config ``cls`` from a nested dict. Unknown keys, wrong types and out-of-range values raise
    :class:`ConfigError` naming the dotted key. Missing keys take their defaults."""
    if not isinstance(data, dict):
        where = f"{prefix.rstrip('.')} " if prefix else "the top level "
        raise ConfigError(f"{where}must be a table of settings (key = value), got {type(data).__name__} {data!r:.60}")
    hints = _type_hints(cls)
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    retired = getattr(cls, "RETIRED", {})
    for key in [k for k in data if k in retired and k not in known]:
        if prefix + key not in _WARNED_RETIRED:  # once per process: every checkpoint of an old run holds it
            _WARNED_RETIRED.add(prefix + key)
            log.warning("ignoring the retired setting %s%s (%s)", prefix, key, retired[key])
        data = {k: v for k, v in data.items() if k != key}
    for key in data:
        if key not in known:
            allowed = ", ".join(sorted(known))
            raise ConfigError(f"unknown setting {prefix}{key}; allowed keys here: {allowed}")
    kwargs = {k: _coerce(prefix + k, v, hints[k]) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        msg = str(err)
        raise ConfigError(msg if msg.startswith(prefix) else prefix + msg) from None


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    """Set the dotted ``key`` in the nested dict ``data``; unknown keys raise :class:`ConfigError`."""
    node = data
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        if part not in node or not isinstance(node[part], dict):
            raise ConfigError(f"unknown setting {'.'.join(parts[: i + 1])} (in --set {key}=...)")
        node = node[part]
    if parts[-1] not in node:
        raise ConfigError(f"unknown setting {key}; allowed keys here: {', '.join(sorted(node))}")
    node[parts[-1]] = value


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """The resolved annotations of a config class, once per class: resolving them evaluates every annotation's
    string (``from __future__ import annotations``), about 2.5 ms, and configs are built thousands of times
    (every ``dataclasses.replace``)."""
    return get_type_hints(cls)


def _refuse_retired(cls: type, key: str) -> None:
    """ConfigError with the reason when the dotted ``key`` names a retired setting of ``cls``'s tree."""
    *path, last = key.split(".")
    for part in path:
        tp = _type_hints(cls).get(part) if is_dataclass(cls) else None
        if tp is None or not is_dataclass(tp):
            return  # not a table: _set_dotted names the unknown key
        cls = tp
    reason = getattr(cls, "RETIRED", {}).get(last)
    if reason is not None:
        raise ConfigError(f"{key} was removed: {reason}")


def parse_value(text: str) -> Any:
    """Parse a command-line value with TOML rules (``0.5``, ``true``, ``[1, 2]``, ``"x"``); bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(cfg: T, overrides: list[str]) -> T:
    """Apply ``key=value`` strings (``--set world.plane.distance_m=0.5``), then validate once, so that settings
    which must change together (e.g. two lengths that must divide) can be given together."""
    data = to_dict(cfg)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, text = item.split("=", 1)
        _refuse_retired(type(cfg), key.strip())
        _set_dotted(data, key.strip(), parse_value(text.strip()))
    return from_dict(type(cfg), data)


def load_toml(cls: type[T], path: str | Path) -> T:
    """Read a config file (TOML, or YAML by suffix) into ``cls``; errors name the file and key."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read config file {path}: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"config file {path} is not UTF-8 text (byte {err.start}); is it a config file?") from None
    try:
        if path.suffix in (".yaml", ".yml"):
            data = _load_yaml(text)
        else:
            data = tomllib.loads(text)
    except Exception as err:  # noqa: BLE001 - any parse error becomes a clear config error
        raise ConfigError(f"cannot parse config file {path}: {err}") from None
    try:
        return from_dict(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


# YAML 1.1 (PyYAML) reads 1e6 as a string: a float needs a dot there. Accept what YAML 1.2 and TOML accept.
_YAML_FLOAT = re.compile(r"""^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$
    |^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$""", re.X)


def _load_yaml(text: str) -> Any:
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    # Tried after YAML's own int and float patterns, so integers stay integers.
    Loader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML_FLOAT, list("-+0123456789."))
    data = yaml.load(text, Loader=Loader)  # noqa: S506 - a SafeLoader subclass
    return {} if data is None else data


def save_toml(cfg: Any, path: str | Path) -> None:
    """Write the fully resolved config as TOML."""
    Path(path).write_text(tomli_w.dumps(to_dict(cfg)))


def describe(cls: type, prefix: str = "", instance: Any = None) -> list[str]:
    """One line per setting: dotted key, default, allowed range and doc (for ``pursuit config``). Defaults are read
    off a default instance, so a nested config whose parent sets other defaults shows the parent's."""
    lines = []
    hints = _type_hints(cls)
    instance = cls() if instance is None else instance
    for f in fields(cls):
        tp = hints[f.name]
        default = getattr(instance, f.name)
        if is_dataclass(tp):
            lines += describe(tp, prefix + f.name + ".", default)
            continue
        meta = dict(f.metadata)
        rng = f" {_range_text(meta)}" if meta.get("low") is not None or meta.get("high") is not None else ""
        lines.append(f"{prefix}{f.name} = {default!r} ({_type_name(tp)}{rng}) {meta.get('doc', '')}".rstrip())
    return lines


__all__ = [
    "ConfigError",
    "Validated",
    "apply_overrides",
    "describe",
    "differing_keys",
    "from_dict",
    "load_toml",
    "param",
    "parse_value",
    "save_toml",
    "to_dict",
]
