"""A config as plain values, as yaml text (``--print-config``, the run's config.yaml), a diff."""

from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from typing import Any

import yaml

from monopp.config.build import _join
from monopp.config.schema import Config


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A config (or any part of it) as nested plain python values, tuples as lists.

    Args:
        cfg: A config dataclass instance.

    Returns:
        The nested dict; ``config_from_dict`` of it gives ``cfg`` back.
    """
    out: dict[str, Any] = {}
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value):
            value = config_to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


class _Dumper(yaml.SafeDumper):
    """Block-style mappings with the lists on one line (``source_frames: [-1, 1]``)."""


_Dumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data,
                                                         flow_style=True))


def dump_yaml(cfg: Config) -> str:
    """The config as yaml text that ``load_config`` reads back to an equal config.

    Args:
        cfg: The config.

    Returns:
        Yaml text, keys in schema order.
    """
    return yaml.dump(config_to_dict(cfg), Dumper=_Dumper, sort_keys=False)


def _flatten(data: Mapping[str, Any], path: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        sub = _join(path, key)
        out.update(_flatten(value, sub) if isinstance(value, Mapping) else {sub: value})
    return out


def config_diff(a: Config, b: Config) -> list[str]:
    """The dotted paths of the fields whose values differ between two configs.

    Args:
        a: One config.
        b: The other config.

    Returns:
        The sorted dotted paths.
    """
    flat_a, flat_b = _flatten(config_to_dict(a)), _flatten(config_to_dict(b))
    return sorted(k for k in flat_a.keys() | flat_b.keys() if flat_a.get(k) != flat_b.get(k))
