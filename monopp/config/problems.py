"""What is wrong with a configuration: one :class:`ConfigProblem` per fault, all raised at once.

Building (:mod:`monopp.config.build`), validation (:mod:`monopp.config.validate`) and loading
(:mod:`monopp.config.load`) collect problems instead of stopping at the first; a
:class:`ConfigError` carries every one of them, one line each, each naming its dotted path.
"""

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any


class _NoValue:
    def __repr__(self) -> str:
        return "<no value>"


NO_VALUE: Any = _NoValue()
"""The ``value`` of a problem that is not about a value (unknown key, missing file)."""


@dataclass(frozen=True)
class ConfigProblem:
    """One thing wrong with a configuration.

    Attributes:
        path: Dotted path of the key (``data.height``), or the file / token at fault.
        value: The offending value, or NO_VALUE when the problem is not about a value.
        expected: What was expected (printed after "expected"), or, without a value, the
            problem itself (``unknown key``).
        suggestion: A close valid alternative ("did you mean"), if any.
    """

    path: str
    value: Any
    expected: str
    suggestion: str | None = None

    def __str__(self) -> str:
        if self.value is NO_VALUE:
            line = f"{self.path}: {self.expected}"
        else:
            shown = repr(self.value)
            shown = shown if len(shown) <= 80 else shown[:77] + "..."
            line = f"{self.path} = {shown}: expected {self.expected}"
        if self.suggestion is not None:
            line += f" (did you mean {self.suggestion!r}?)"
        return line


class ConfigError(ValueError):
    """Raised with every problem of a configuration at once; ``str()`` gives one per line.

    Attributes:
        problems: The problems, in the order they were found.
    """

    def __init__(self, problems: Iterable[ConfigProblem]):
        self.problems: list[ConfigProblem] = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.problems,)
