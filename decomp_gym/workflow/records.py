"""The JSON form of the stages' records: one rule for every frozen dataclass whose fields are JSON values, so that
``design.json`` reads back field by field, each checked against its type."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, TypeVar

from .._validate import check_field
from ..fileformat import read_number

__all__ = ["Record"]

_R = TypeVar("_R", bound="Record")


class Record:
    """A mix-in for frozen dataclasses of ``str``, ``int``, ``float``, ``bool``, ``None``, other records and tuples
    of them: :meth:`to_dict` writes the fields by name (tuples as lists), :meth:`from_dict` reads them back and
    raises ``ValueError`` naming the first field that is missing or of the wrong type. Floats may be infinite or
    NaN; they read back from the strings ``"inf"``, ``"-inf"`` and ``"nan"`` that ``design.json`` holds them as."""

    def to_dict(self) -> dict:
        """JSON form: the fields by name."""
        return {f.name: _out(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls: type[_R], data) -> _R:
        """Inverse of :meth:`to_dict`."""
        data = check_field(f"a {cls.__name__} record", data, dict)
        hints = typing.get_type_hints(cls)
        values = {}
        for f in dataclasses.fields(cls):
            if f.name not in data:
                if f.default is not dataclasses.MISSING:
                    continue
                raise ValueError(f"a {cls.__name__} record lacks {f.name!r}")
            values[f.name] = _read(f.name, data[f.name], hints[f.name])
        return cls(**values)


def _out(value):
    if isinstance(value, Record):
        return value.to_dict()
    if isinstance(value, tuple):
        return [_out(v) for v in value]
    return value


def _read(name: str, value, kind) -> Any:
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _read(name, value, inner)
    if origin is tuple:
        items = check_field(name, value, list)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_read(name, v, args[0]) for v in items)
        if len(items) != len(args):
            raise ValueError(f"{name} must have {len(args)} entries, got {len(items)}")
        return tuple(_read(name, v, a) for v, a in zip(items, args))
    if isinstance(kind, type) and issubclass(kind, Record):
        return kind.from_dict(value)
    if kind is float:
        return read_number(name, value)
    return check_field(name, value, kind)
