"""Loading a config: yaml files merged left to right, ``a.b=value`` overrides, then checks.

Nested mappings merge key by key, lists and scalars replace; the merged mapping is built into
a :class:`~monopp.config.schema.Config` (types checked) and validated (invariants), and every
problem found on the way is raised at once in one :class:`~monopp.config.problems.ConfigError`.
"""

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from monopp.config.build import _build
from monopp.config.problems import NO_VALUE, ConfigError, ConfigProblem
from monopp.config.schema import Config
from monopp.config.validate import _validate


def _finish(tree: Any, problems: list[ConfigProblem]) -> Config:
    """Build and validate; raise every problem (earlier ones first) if there are any."""
    cfg = _build(Config(), tree, "", problems)
    problems.extend(_validate(cfg, rejected={p.path for p in problems}))
    if problems:
        raise ConfigError(problems)
    return cfg


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """Build a config from a (partial) nested mapping, e.g. the one stored in a checkpoint.

    Args:
        data: Nested mapping of plain values; missing keys take the defaults.

    Returns:
        The validated config.

    Raises:
        ConfigError: With every problem found.
    """
    return _finish(data, [])


def _merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge: nested mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_yaml(path: Path, problems: list[ConfigProblem]) -> Mapping[str, Any]:
    """The mapping in one yaml file; {} (with a problem recorded) when it cannot be used."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        problems.append(ConfigProblem(str(path), NO_VALUE, "config file not found"))
        return {}
    except OSError as error:
        problems.append(ConfigProblem(str(path), NO_VALUE, f"cannot read ({error.strerror})"))
        return {}
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else str(path)
        reason = getattr(error, "problem", None) or str(error)
        problems.append(ConfigProblem(where, NO_VALUE, f"invalid yaml ({reason})"))
        return {}
    if data is None:  # an empty file
        return {}
    if not isinstance(data, Mapping):
        problems.append(ConfigProblem(
            str(path), NO_VALUE, f"the top level must be a mapping, not {type(data).__name__}"))
        return {}
    return data


def _parse_override(token: str, problems: list[ConfigProblem]) -> dict[str, Any]:
    """``a.b=value`` as the nested mapping {a: {b: value}}; {} for a malformed token."""
    key, sep, text = token.partition("=")
    keys = key.strip().split(".")
    if not sep or not all(keys):
        problems.append(ConfigProblem("override", token, "key.path=value with a non-empty key"))
        return {}
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        problems.append(ConfigProblem(key.strip(), text, "a yaml value"))
        return {}
    for name in reversed(keys):
        value = {name: value}
    return value


def load_config(paths: Iterable[str | Path] = (), overrides: Iterable[str] = ()) -> Config:
    """Load yaml files (merged left to right), apply ``a.b=value`` overrides, validate.

    Args:
        paths: Yaml files, each a partial nested mapping; later files win.
        overrides: Tokens ``dotted.key=value``, applied last and in order; each value is parsed
            as yaml (``1e-4``, ``[1, 2]``, ``true``, ``null``).

    Returns:
        The validated config.

    Raises:
        ConfigError: With every problem found (files, overrides, keys, types, invariants).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if isinstance(overrides, str):
        overrides = [overrides]
    problems: list[ConfigProblem] = []
    tree: dict[str, Any] = {}
    for path in paths:
        tree = _merge(tree, _read_yaml(Path(path), problems))
    for token in overrides:
        tree = _merge(tree, _parse_override(token, problems))
    return _finish(tree, problems)
