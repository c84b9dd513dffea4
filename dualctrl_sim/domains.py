"""The domains of settings: what values a setting accepts, checked with one clear message.

Each domain converts a value read from TOML or the command line to the setting's type and
checks it (NaN and infinity included), raising :class:`ConfigError` with a one-line
message that names the setting; ``describe`` says in words what it accepts, for the
field reference and the command-line help.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


class ConfigError(ValueError):
    """A user-supplied setting is unknown or invalid (reported as one line, exit code 2)."""


def _number_text(x: float) -> str:
    """A bound as a person writes it: ``1`` rather than ``1.0``, ``1e-06`` as is."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(x)


@dataclass(frozen=True)
class Real:
    """A real number in an interval; finite unless ``allow_inf`` (then ``+inf`` is
    accepted too, with ``inf_means`` saying what it stands for)."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    allow_inf: bool = False
    inf_means: str = ""

    def convert(self, name: str, value: Any) -> float:
        """``value`` as a float, or ConfigError if it is not a number."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name}: expected a number, got {value!r}")
        return float(value)

    def check(self, name: str, value: float) -> None:
        """ConfigError unless ``value`` lies in the domain."""
        if value == math.inf and self.allow_inf:
            return
        inside = math.isfinite(value)
        inside = inside and (value > self.low if self.low_open else value >= self.low)
        inside = inside and (value < self.high if self.high_open else value <= self.high)
        if not inside:
            raise ConfigError(f"{name}: must be {self.describe()}, got {value!r}")

    def describe(self) -> str:
        """The domain in words, e.g. ``a positive number`` or ``in [0, 1]``."""
        extra = f" (inf: {self.inf_means})" if self.allow_inf else ""
        if self.high == math.inf:
            if self.low == 0:
                return ("a positive number" if self.low_open else "a non-negative number") + extra
            if self.low == -math.inf:
                return "a finite number" + extra
            relation = "above" if self.low_open else "at least"
            return f"a number {relation} {_number_text(self.low)}" + extra
        left = "(" if self.low_open or self.low == -math.inf else "["
        right = ")" if self.high_open else "]"
        low = "-inf" if self.low == -math.inf else _number_text(self.low)
        return f"in {left}{low}, {_number_text(self.high)}{right}" + extra


@dataclass(frozen=True)
class Integer:
    """An integer in ``[low, high]``."""

    low: int = 0
    high: int = 2**63 - 1

    def convert(self, name: str, value: Any) -> int:
        """``value`` as an int, or ConfigError if it is not an integer."""
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        return value

    def check(self, name: str, value: int) -> None:
        """ConfigError unless ``low <= value <= high``."""
        if value < self.low:
            raise ConfigError(f"{name}: must be at least {self.low}, got {value}")
        if value > self.high:
            raise ConfigError(f"{name}: must be at most {self.high}, got {value}")

    def describe(self) -> str:
        """The domain in words."""
        if self.high == 2**63 - 1:
            return f"an integer, at least {self.low}"
        return f"an integer in [{self.low}, {self.high}]"


@dataclass(frozen=True)
class Choice:
    """One of a few names."""

    values: tuple[str, ...]

    def convert(self, name: str, value: Any) -> str:
        """``value`` itself if it is a string, else ConfigError."""
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected one of {list(self.values)}, got {value!r}")
        return value

    def check(self, name: str, value: str) -> None:
        """ConfigError unless ``value`` is one of the names."""
        if value not in self.values:
            raise ConfigError(f"{name}: expected one of {list(self.values)}, got {value!r}")

    def describe(self) -> str:
        """The domain in words."""
        return "one of " + ", ".join(f"`{v}`" for v in self.values)


@dataclass(frozen=True)
class Flag:
    """``true`` or ``false``."""

    def convert(self, name: str, value: Any) -> bool:
        """``value`` itself if it is a bool, else ConfigError."""
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true or false, got {value!r}")
        return value

    def check(self, name: str, value: bool) -> None:
        """Every bool is in the domain."""

    def describe(self) -> str:
        """The domain in words."""
        return "`true` or `false`"


@dataclass(frozen=True)
class Text:
    """A string without further constraint (its meaning is checked where it is used, e.g.
    a file that must load)."""

    what: str = "a string"

    def convert(self, name: str, value: Any) -> str:
        """``value`` itself if it is a string, else ConfigError."""
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
        return value

    def check(self, name: str, value: str) -> None:
        """Every string is in the domain (NUL characters aside, which no path holds)."""
        if "\x00" in value:
            raise ConfigError(f"{name}: must not contain NUL characters")

    def describe(self) -> str:
        """The domain in words."""
        return self.what


@dataclass(frozen=True)
class Vector:
    """A list of ``length`` numbers, each in the ``element`` domain."""

    length: int
    element: Real

    def convert(self, name: str, value: Any) -> tuple[float, ...]:
        """``value`` as a tuple of floats, or ConfigError if it is not such a list."""
        numbers = isinstance(value, list | tuple) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        )
        if not numbers or len(value) != self.length:
            raise ConfigError(f"{name}: expected a list of {self.length} numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def check(self, name: str, value: tuple[float, ...]) -> None:
        """ConfigError unless every entry lies in the element domain."""
        for i, v in enumerate(value):
            self.element.check(f"{name}[{i}]", v)

    def describe(self) -> str:
        """The domain in words."""
        return f"a list of {self.length} numbers, each {self.element.describe()}"


@dataclass(frozen=True)
class PerComponent:
    """One number for every component, or a list of ``length`` numbers, one each (the
    components named by ``names``), each in the ``element`` domain. The value is kept as
    given (a number stays a number); :func:`components` spreads it out."""

    length: int
    element: Real
    names: tuple[str, ...]

    def convert(self, name: str, value: Any) -> float | tuple[float, ...]:
        """``value`` as a float or a tuple of floats, or ConfigError if it is neither a
        number nor a list of ``length`` numbers."""
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        numbers = isinstance(value, list | tuple) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        )
        if not numbers or len(value) != self.length:
            raise ConfigError(
                f"{name}: expected a number or a list of {self.length} numbers "
                f"({', '.join(self.names)}), got {value!r}"
            )
        return tuple(float(v) for v in value)

    def check(self, name: str, value: float | tuple[float, ...]) -> None:
        """ConfigError unless every entry lies in the element domain."""
        if isinstance(value, tuple):
            for component, v in zip(self.names, value, strict=True):
                self.element.check(f"{name}[{component}]", v)
        else:
            self.element.check(name, value)

    def describe(self) -> str:
        """The domain in words."""
        return (
            f"a number, or a list of {self.length} ({', '.join(self.names)}), each "
            f"{self.element.describe()}"
        )


def components(value: float | tuple[float, ...], length: int) -> tuple[float, ...]:
    """A :class:`PerComponent` setting's value for each of its ``length`` components."""
    if isinstance(value, tuple):
        return value
    return (float(value),) * length


Domain = Real | Integer | Choice | Flag | Text | Vector | PerComponent
