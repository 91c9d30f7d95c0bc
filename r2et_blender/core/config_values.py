"""One reading of a JSON value into a config dataclass field, for every config of the project
(the R²ET network's, training's). The field's default says the type: a JSON number is taken for a
float, an integral number for an int, a list for a tuple (of the default's element type); a bool
is never a number. Why one function: the configs are written by ``to_dict`` and read back from
files a user may edit, and two readers had drifted (one took ``64.0`` for an int, one did not;
one could not read the tuples it wrote)."""
from __future__ import annotations

from dataclasses import fields
from typing import Any, Callable, Mapping

from .errors import R2ETError

__all__ = ["config_value", "config_fields"]


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def config_value(what: str, key: str, value: Any, default: Any) -> Any:
    """``value`` as the type of ``default``; R2ETError naming ``what`` and ``key`` when it is not
    one."""
    bad = R2ETError(f"{what} field {key} has a value of the wrong type: {value!r}")
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise bad
        floats = any(isinstance(d, float) for d in default)
        template = 0.0 if floats else 0
        return tuple(config_value(what, key, v, template) for v in value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad
        return value
    if isinstance(default, int):
        if not _number(value) or int(value) != value:
            raise bad
        return int(value)
    if isinstance(default, float):
        if not _number(value):
            raise bad
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad
        return value
    raise bad


def config_fields(cls, data: Any, what: str, readers: Mapping[str, Callable[[Any], Any]] | None = None) -> dict:
    """The keyword arguments of dataclass ``cls`` from the mapping ``data`` (fields absent from it
    keep their defaults): unknown fields and values of the wrong type are R2ETErrors naming
    ``what``; a field in ``readers`` is read by its own function (a nested config)."""
    if not isinstance(data, Mapping):
        raise R2ETError(f"{what} must be a mapping, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(map(str, data)) - known)
    if unknown:
        raise R2ETError(f"{what} has unknown field(s): {', '.join(unknown)}")
    readers = readers or {}
    defaults = cls()
    return {key: readers[key](value) if key in readers else config_value(what, key, value, getattr(defaults, key))
            for key, value in data.items()}
