"""Building a config from a nested mapping, checking each value against its field's type.

Unknown keys get a "did you mean" (a sibling of a similar name, or the field of that name
elsewhere in the schema); a rejected value is recorded as a problem and its field keeps its
previous value, so that building always completes and every problem is found.
"""

import dataclasses
import difflib
import math
import types
from collections.abc import Iterable, Mapping
from dataclasses import fields, is_dataclass
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from monopp.config.problems import NO_VALUE, ConfigProblem
from monopp.config.schema import Config

_INVALID: Any = object()  # returned by _convert for a value that was rejected
_UNION_TYPES = (Union, types.UnionType)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _closest(word: str, candidates: Iterable[str]) -> str | None:
    matches = difflib.get_close_matches(word, list(candidates), n=1)
    return matches[0] if matches else None


def _leaf_paths(cls: type, path: str = "") -> list[str]:
    """Every dotted field path of a config dataclass."""
    out = []
    for name, tp in get_type_hints(cls).items():
        sub = _join(path, name)
        out.extend(_leaf_paths(tp, sub) if is_dataclass(tp) else [sub])
    return out


def _unknown_key(cls: type, path: str, key: str) -> ConfigProblem:
    """An unknown key, with a sibling of a similar name or a field of that name elsewhere."""
    sibling = _closest(key, [f.name for f in fields(cls)])
    if sibling is not None:
        suggestion = _join(path, sibling)
    else:
        elsewhere = [p for p in _leaf_paths(Config) if p.rsplit(".", 1)[-1] == key]
        suggestion = elsewhere[0] if elsewhere else None
    return ConfigProblem(_join(path, key), NO_VALUE, "unknown key", suggestion)


def _describe(tp: Any) -> str:
    """The type ``tp`` in words, as it follows "expected"."""
    origin, args = get_origin(tp), get_args(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        return f"a list of {_describe(args[0])}"
    if origin in _UNION_TYPES:
        return " or ".join("null" if a is type(None) else _describe(a) for a in args)
    if is_dataclass(tp):
        return "a mapping"
    return {bool: "bool (true or false)"}.get(tp, tp.__name__)


def _build(base: Any, data: Any, path: str, problems: list[ConfigProblem]) -> Any:
    """Overlay the mapping ``data`` onto the config dataclass instance ``base``.

    Keys absent from ``data`` keep the value of ``base``; rejected values too (after their
    problem is recorded), so that building always completes and every problem is found.
    """
    cls = type(base)
    if not isinstance(data, Mapping):
        problems.append(ConfigProblem(path or "config", data, "a mapping"))
        return base
    hints = get_type_hints(cls)
    for key in data:
        if key not in hints:
            problems.append(_unknown_key(cls, path, str(key)))
    changes = {}
    for name, tp in hints.items():
        if name in data:
            value = _convert(data[name], tp, _join(path, name), problems, getattr(base, name))
            if value is not _INVALID:
                changes[name] = value
    return dataclasses.replace(base, **changes)


def _convert(value: Any, tp: Any, path: str, problems: list[ConfigProblem],
             current: Any = None) -> Any:
    """Check ``value`` against the type ``tp``; the converted value, or _INVALID."""
    origin, args = get_origin(tp), get_args(tp)

    def reject(expected: str = _describe(tp), suggestion: str | None = None) -> Any:
        problems.append(ConfigProblem(path, value, expected, suggestion))
        return _INVALID

    if is_dataclass(tp):
        return _build(current if isinstance(current, tp) else tp(), value, path, problems)
    if origin in _UNION_TYPES:  # X | None
        if value is None:
            return None if type(None) in args else reject()
        (inner,) = [a for a in args if a is not type(None)]
        inner_problems: list[ConfigProblem] = []
        result = _convert(value, inner, path, inner_problems, current)
        problems.extend(dataclasses.replace(p, expected=f"{p.expected} or null")
                        if p.path == path else p for p in inner_problems)
        return result
    if origin is Literal:
        if any(type(value) is type(a) and value == a for a in args):
            return value
        words = [a for a in args if isinstance(a, str)]
        return reject(suggestion=_closest(value, words) if isinstance(value, str) else None)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            return reject()
        items = [_convert(v, args[0], f"{path}[{i}]", problems) for i, v in enumerate(value)]
        return _INVALID if any(item is _INVALID for item in items) else tuple(items)
    if tp is bool:
        return value if isinstance(value, bool) else reject()
    if tp is int:
        return value if isinstance(value, int) and not isinstance(value, bool) else reject()
    if tp is str:
        return value if isinstance(value, str) else reject()
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            return reject()
        try:
            number = float(value)  # strings too: yaml reads 1e-4 (no dot) as a string
        except ValueError:
            return reject()
        return number if math.isfinite(number) else reject("a finite float")
    raise TypeError(f"config field {path} has an unsupported type {tp!r}")
