"""Strict YAML loading of the simulator's dataclasses.

Every scene object of :mod:`sonoptic.sim.scene` is a frozen dataclass whose field names
carry their unit (``_m``, ``_deg``, ``_hz``, ``_mps``, ``_db``, ``_per_m``). A YAML
mapping is turned into such an object by :func:`from_mapping`, which

* rejects unknown keys, naming the full key path and suggesting the closest field
  (a key that differs only by its unit suffix, e.g. ``tilt_rad`` for ``tilt_deg``, is
  reported as a *wrong unit*);
* rejects values of the wrong type (a string such as ``"35 cm"`` where a number in
  metres is expected), naming the key;
* re-raises the dataclass's own validation errors (negative sizes, out-of-range
  angles, ...) with the full key path.

:func:`to_mapping` is the inverse, used by ``sonoptic simulate --print-defaults``.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from sonoptic.errors import ConfigKeyError

__all__ = ["SceneConfigError", "from_mapping", "load_yaml", "to_mapping"]

T = TypeVar("T")

_UNIT_SUFFIXES = ("_m", "_deg", "_rad", "_hz", "_mps", "_db", "_per_m", "_rgb", "_mm", "_cm",
                  "_s", "_ns", "_ft", "_khz", "_px")


class SceneConfigError(ConfigKeyError):
    """A simulator configuration value or key is invalid (key path, message, source file)."""


def _stem(name: str) -> str:
    for suf in sorted(_UNIT_SUFFIXES, key=len, reverse=True):
        if name.endswith(suf):
            return name[: -len(suf)]
    return name


def _unknown_key_message(key: str, allowed: list[str]) -> str:
    same_stem = [a for a in allowed if _stem(a) == _stem(key) and a != key]
    if same_stem:
        return (f"unknown key {key!r}: wrong unit, this schema uses {same_stem[0]!r} "
                f"(units are part of the key name)")
    close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown key {key!r}{hint}; allowed keys: {', '.join(sorted(allowed))}"


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _convert(value: Any, tp: Any, path: str) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], path)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise SceneConfigError(path, f"expected a mapping of {tp.__name__} fields, "
                                         f"got {type(value).__name__} {value!r}")
        return from_mapping(tp, value, path=path)
    if origin is tuple:
        item_types = get_args(tp)
        if not isinstance(value, list | tuple):
            raise SceneConfigError(path, f"expected a list, got {type(value).__name__} {value!r}")
        if len(item_types) == 2 and item_types[1] is Ellipsis:
            return tuple(_convert(v, item_types[0], _join(path, i)) for i, v in enumerate(value))
        if len(value) != len(item_types):
            raise SceneConfigError(path, f"expected a list of {len(item_types)} values, "
                                         f"got {len(value)}: {list(value)!r}")
        return tuple(_convert(v, a, _join(path, i))
                     for i, (v, a) in enumerate(zip(value, item_types, strict=True)))
    if tp is bool:
        if not isinstance(value, bool):
            raise SceneConfigError(path, f"expected true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            unit = _unit_word(path)
            raise SceneConfigError(path, f"expected a number{unit}, got {value!r} "
                                         "(write plain numbers; the unit is in the key name)")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise SceneConfigError(path, f"expected an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise SceneConfigError(path, f"expected a string, got {value!r}")
        return value
    if origin is typing.Literal:
        if value not in get_args(tp):
            raise SceneConfigError(path, f"expected one of {list(get_args(tp))}, got {value!r}")
        return value
    return value


def _unit_word(path: str) -> str:
    name = path.rsplit(".", 1)[-1].split("[")[0]
    words = {"_m": " in metres", "_deg": " in degrees", "_rad": " in radians", "_hz": " in hertz",
             "_mps": " in metres per second", "_db": " in decibels", "_per_m": " per metre"}
    for suf, word in sorted(words.items(), key=lambda kv: -len(kv[0])):
        if name.endswith(suf) or f"{suf}_" in name:
            return word
    return ""


def from_mapping(cls: type[T], data: Mapping[str, Any], *, path: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, strictly.

    Parameters
    ----------
    cls : type
        A dataclass of :mod:`sonoptic.sim.scene`.
    data : mapping
        Field values; missing fields take their defaults.
    path : str, optional
        Key path of ``data`` for error messages.

    Raises
    ------
    SceneConfigError
        Unknown key, wrong type or a value the dataclass rejects; the message names the key.
    """
    if not isinstance(data, Mapping):
        raise SceneConfigError(path, f"expected a mapping, got {type(data).__name__} {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if not isinstance(key, str) or key not in fields:
            raise SceneConfigError(path or cls.__name__,
                                   _unknown_key_message(str(key), list(fields)))
        kwargs[key] = _convert(value, hints[key], _join(path, key))
    try:
        return cls(**kwargs)
    except SceneConfigError as exc:
        raise SceneConfigError(_join(path, exc.key) if exc.key else path, exc.reason) from None


def to_mapping(obj: Any) -> Any:
    """Plain YAML-friendly form (dicts, lists, floats) of a scene dataclass."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.init}
    if isinstance(obj, tuple | list):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, float):
        return float(obj)
    return obj


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file, turning syntax errors into :class:`SceneConfigError`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneConfigError("", f"cannot read {p}: {exc.strerror}", source=str(p)) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SceneConfigError("", f"invalid YAML: {exc}", source=str(p)) from None
