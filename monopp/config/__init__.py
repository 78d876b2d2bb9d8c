"""The configuration schema: nested frozen dataclasses, loading, validation and printing.

A run is described by one :class:`Config`. It is built from a chain of partial yaml files (merged
left to right: nested mappings merge key by key, lists and scalars replace) and trailing
``a.b=value`` override strings, then checked. Every problem found - unknown keys (with a "did
you mean"), wrong types and broken invariants - is collected and raised at once in a single
:class:`ConfigError`, one line per problem, each naming its dotted path.

Units: lengths in metres, angles in degrees, flows in pixels at 640 px image width, sizes in
pixels. Configs are immutable; derive a new one with ``dataclasses.replace``.

The package, one concern a module: :mod:`~monopp.config.schema` (the dataclasses),
:mod:`~monopp.config.problems` (ConfigProblem, ConfigError), :mod:`~monopp.config.build`
(mapping to config, type checks), :mod:`~monopp.config.validate` (invariants),
:mod:`~monopp.config.load` (yaml files and overrides) and :mod:`~monopp.config.dump` (plain
values, yaml text, diff). Every public name is importable from ``monopp.config``.
"""

from monopp.config.dump import config_diff, config_to_dict, dump_yaml
from monopp.config.load import config_from_dict, load_config
from monopp.config.problems import NO_VALUE, ConfigError, ConfigProblem
from monopp.config.schema import (
    Config,
    DataConfig,
    FlatMaskConfig,
    LossConfig,
    ModelConfig,
    OptimConfig,
    ResNetLayers,
    ScheduleConfig,
    StageConfig,
    SyntheticDataConfig,
    TrainConfig,
)

__all__ = [
    "Config",
    "ConfigError",
    "ConfigProblem",
    "DataConfig",
    "FlatMaskConfig",
    "LossConfig",
    "ModelConfig",
    "NO_VALUE",
    "OptimConfig",
    "ResNetLayers",
    "ScheduleConfig",
    "StageConfig",
    "SyntheticDataConfig",
    "TrainConfig",
    "config_diff",
    "config_from_dict",
    "config_to_dict",
    "dump_yaml",
    "load_config",
]
