"""Parameter declarations: each tunable value declared once, on its dataclass.

A parameter is a dataclass field made by :func:`param`: its default, unit, bounds and
meaning live in the field's metadata. The dataclass validates itself from them
(:func:`validate`, called by ``__post_init__``), and ``sinsd.config`` builds the TOML
schema, its error messages and the documented example file from the same metadata, so
a default, a bound or a unit cannot exist twice.

Units are SI. An angle is stored in radians (``unit`` starting with ``rad``); its
configuration key is the field name with ``_rad`` spelled ``_deg``, in degrees. Nothing
here may import more than the standard library: ``nav`` declares its parameters with it.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import MISSING
from typing import Any

__all__ = ["ParamError", "ParamSpec", "param", "spec", "specs", "validate"]


class ParamError(ValueError):
    """A value outside what its declaration allows; the message names the parameter."""


@dataclasses.dataclass(frozen=True, slots=True)
class ParamSpec:
    """What a parameter's metadata declares."""

    unit: str
    """SI unit (``s``, ``m/s²``, ``rad/s``, ``µT``, ``Hz``; ``""`` for a number or switch)."""
    doc: str
    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    choices: tuple[str, ...] = ()
    config: bool = True
    """False: an internal constant, not a configuration key."""
    parse: Callable[[Any], Any] | None = None
    """Turns a configuration value (string, list) into the stored value; raises ValueError."""
    show: Callable[[Any], Any] | None = None
    """The inverse of ``parse``: the stored value as a configuration value."""
    path: bool = False
    """A file path: relative paths are taken relative to the configuration file."""
    profile: bool = False
    """Its default is set by a preset (``[dead_reckoning] profile``) unless given."""

    @property
    def angular(self) -> bool:
        return self.unit.startswith("rad")


def param(
    default: Any = MISSING,
    *,
    doc: str,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    choices: Sequence[str] = (),
    factory: Callable[[], Any] | None = None,
    config: bool = True,
    parse: Callable[[Any], Any] | None = None,
    show: Callable[[Any], Any] | None = None,
    path: bool = False,
    profile: bool = False,
) -> Any:
    """A dataclass field declaring one parameter (``default`` or ``factory`` required)."""
    meta = {
        "param": ParamSpec(
            unit, doc, gt, ge, le, tuple(choices), config, parse, show, path, profile
        )
    }
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def spec(f: dataclasses.Field) -> ParamSpec | None:
    """The declaration of a field made by :func:`param`, else None."""
    return f.metadata.get("param")


_HINTS: dict[type, dict[str, Any]] = {}


def specs(cls: type) -> list[tuple[dataclasses.Field, ParamSpec, Any]]:
    """(field, declaration, type) of every :func:`param` field of a dataclass, in order."""
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    return [(f, s, hints[f.name]) for f in dataclasses.fields(cls) if (s := spec(f)) is not None]


def check(name: str, s: ParamSpec, typ: Any, value: Any, shown_scale: float = 1.0) -> Any:
    """``value`` checked against its declaration (and converted: int → float); or ParamError.

    ``shown_scale`` converts numbers for the message (degrees for a value given in them)."""
    optional = False
    args = typing.get_args(typ)
    if typing.get_origin(typ) in (typing.Union, types.UnionType):
        optional = type(None) in args
        rest = [a for a in args if a is not type(None)]
        typ = rest[0] if len(rest) == 1 else typ
    if value is None:
        if optional:
            return None
        raise ParamError(f"{name}: a value is required")
    if s.parse is not None:
        return value  # parsed values are checked by their parser
    if typ is bool:
        if not isinstance(value, bool):
            raise ParamError(f"{name}: expected true or false, got {value!r}")
        return value
    if typ is int or typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{name}: expected a number, got {type(value).__name__} {value!r}")
        if typ is int and not isinstance(value, int):
            raise ParamError(f"{name}: expected an integer, got {value!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: must be finite, got {value!r}")
        _bounds(name, s, value, shown_scale)
        return float(value) if typ is float else value
    if typ is str or typing.get_origin(typ) is typing.Literal:
        if not isinstance(value, str):
            raise ParamError(f"{name}: expected a string, got {type(value).__name__} {value!r}")
        if s.choices and value not in s.choices:
            known = ", ".join(c or '""' for c in s.choices)
            raise ParamError(f"{name}: {value!r} is not one of {known}")
        return value
    origin = typing.get_origin(typ)
    if origin is tuple:
        want = typing.get_args(typ)[0]
        if not isinstance(value, (list, tuple)) or any(
            isinstance(v, bool) or not isinstance(v, want) for v in value
        ):
            what = "strings" if want is str else "integers"
            raise ParamError(f"{name}: expected a list of {what}, got {value!r}")
        if want is int:
            for v in value:
                _bounds(name, s, v, shown_scale)
        return tuple(value)
    return value


def _bounds(name: str, s: ParamSpec, v: float, scale: float) -> None:
    shown = v if scale == 1.0 else v * scale
    if s.gt is not None and not v > s.gt:
        raise ParamError(f"{name}: must be > {s.gt * scale:g}, got {shown!r}")
    if s.ge is not None and not v >= s.ge:
        raise ParamError(f"{name}: must be ≥ {s.ge * scale:g}, got {shown!r}")
    if s.le is not None and not v <= s.le:
        raise ParamError(f"{name}: must be ≤ {s.le * scale:g}, got {shown!r}")


def validate(obj: Any) -> None:
    """Check every :func:`param` field of a dataclass instance; ParamError naming the first
    bad one (``Class.field: ...``). Call it from ``__post_init__``."""
    cls = type(obj)
    for f, s, typ in specs(cls):
        value = getattr(obj, f.name)
        checked = check(f"{cls.__name__}.{f.name}", s, typ, value)
        if checked is not value and type(checked) is not type(value):
            object.__setattr__(obj, f.name, checked)
