"""Parameters: each stage declares its own once (name, type, default, valid range, one line of help);
`MeshOptions`, the CLI flags, the TOML keys, the README's options table and the validation are all
derived from those declarations (VMTK's per-script parameter table, without its hand-forwarding).

A parameter's `name` is the same everywhere: the keyword of the stage function, the `MeshOptions`
field, the TOML key and, with dashes, the flag (`bl_thickness` -> `--bl-thickness`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from vascfem.errors import BadInputError

__all__ = ["Param", "ParamGroup", "check_values"]


@dataclass(frozen=True)
class Param:
    """One parameter of one stage."""

    name: str
    type: type
    """int, float, str or bool; a `str` parameter with `path=True` names a file."""
    default: Any
    help: str
    choices: tuple = ()
    low: float | None = None
    """Smallest valid value (inclusive unless `low_open`)."""
    high: float | None = None
    """Largest valid value (inclusive unless `high_open`)."""
    low_open: bool = False
    high_open: bool = False
    none: str = ""
    """What the value None means (e.g. "automatic"); empty when None is not allowed."""
    path: bool = False
    metavar: str | None = None
    multiple: bool = False
    """The value is a tuple of values of `type` (a flag given repeatedly, a list in TOML); the default
    must be a tuple, and the range applies to each item."""
    nargs: int | None = None
    """Each value is a tuple of this many values of `type` (one flag takes them all: --refine X Y Z R F);
    the range applies to each number, further rules are the stage's."""

    @property
    def flag(self) -> str:
        """The command-line flag: --name-with-dashes."""
        return "--" + self.name.replace("_", "-")

    @property
    def annotation(self):
        """The type of the value: `type`, `type | None` when None is allowed, tuples for nargs and multiple."""
        item = tuple[(self.type,) * self.nargs] if self.nargs else self.type
        if self.multiple:
            return tuple[item, ...]
        return item if self.default is not None else item | None

    def range_text(self) -> str:
        """Return the valid values in words: '> 0', 'in [0, 4]', 'one of a, b'."""
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        if self.low is not None and self.high is not None:
            return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {self.high:g}"
        return ""

    def default_text(self) -> str:
        """Return the default for tables and help: the value, or what None means."""
        if self.default is None or (self.multiple and not self.default):
            return self.none or "none"
        if self.multiple:
            return ", ".join(map(str, self.default))
        if self.nargs:
            return str(self.default)
        if self.type is bool:
            return "on" if self.default else "off"
        return str(self.default)

    def checked(self, value):
        """Return `value` converted to this parameter's type; BadInputError naming the parameter,
        its flag and the valid values when it is out of range."""
        if value is None:
            if self.none or self.default is None:
                return None
            raise self._error(value, "needs a value")
        if self.multiple:
            items = value if isinstance(value, (list, tuple)) else [value]
            return tuple(replace(self, multiple=False, none="").checked(v) for v in items)
        if self.nargs:
            if not isinstance(value, (list, tuple)) or len(value) != self.nargs:
                raise self._error(value, f"takes {self.nargs} values ({self.metavar or 'X ' * self.nargs})".rstrip())
            return tuple(replace(self, nargs=None, none="").checked(v) for v in value)
        rule = self.range_text() or f"a {self.type.__name__}"
        try:
            value = self._convert(value)
        except (TypeError, ValueError):
            raise self._error(value, f"must be {'a whole number' if self.type is int else 'a number' if self.type is float else 'a ' + self.type.__name__}"
                              + (f" {rule}" if self.type in (int, float) and self.range_text() else ""))
        if self.choices and value not in self.choices:
            raise self._error(value, f"must be {rule}")
        if self.type in (int, float):
            too_low = self.low is not None and (value <= self.low if self.low_open else value < self.low)
            too_high = self.high is not None and (value >= self.high if self.high_open else value > self.high)
            if not math.isfinite(value) or too_low or too_high:
                raise self._error(value, f"must be {rule if self.range_text() else 'finite'}")
        return value

    def _convert(self, value):
        if self.type is bool:
            if isinstance(value, bool):
                return value
            raise TypeError
        if self.type is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise TypeError
            return int(value)
        if self.type is float:
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if self.type is str:
            if not isinstance(value, str):
                value = str(value) if self.path and hasattr(value, "__fspath__") else value
            if not isinstance(value, str):
                raise TypeError
            return value
        return self.type(value)

    def _error(self, value, rule: str) -> BadInputError:
        return BadInputError(f"bad option: {self.flag} {rule}, got {value!r} (option {self.name}: {self.help})")


@dataclass(frozen=True)
class ParamGroup:
    """The parameters of one stage, in the order they are listed."""

    stage: str
    title: str
    params: tuple[Param, ...]
    advanced: bool = False
    """Listed in an advanced section of the help and the README (tunables most users leave alone)."""
    _by_name: dict = field(init=False, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "_by_name", {p.name: p for p in self.params})

    def __getitem__(self, name: str) -> Param:
        return self._by_name[name]

    def __iter__(self):
        return iter(self.params)

    def defaults(self) -> dict[str, Any]:
        """Return {name: default} of the group."""
        return {p.name: p.default for p in self.params}

    def check(self, **values) -> dict[str, Any]:
        """Return the values checked and converted; BadInputError for an unknown name or a bad value."""
        return check_values(self.params, values, source=f"{self.stage} stage")


def check_values(params, values: dict, source: str = "options") -> dict[str, Any]:
    """Return `values` checked against `params` (unknown names refused, each value range-checked)."""
    by_name = {p.name: p for p in params}
    unknown = sorted(set(values) - set(by_name))
    if unknown:
        raise BadInputError(f"{source}: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(by_name))}")
    return {name: by_name[name].checked(value) for name, value in values.items()}
