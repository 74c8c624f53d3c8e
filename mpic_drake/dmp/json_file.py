"""The JSON file format of the DMP classes (:class:`JsonFile`, the mixin they share).

A record is a JSON object ``{"type": <class name>, "version": 1, <field>: <value>, ...}``
holding the dataclass's fields in declaration order: arrays as nested lists of numbers, a DMP
object inside another as its own record, an absent objective as ``null``. Floats are written
as Python's shortest round-trip repr (17 significant digits at most), so a load of a saved
object is exact. Files are replaced atomically (:func:`mpic_drake.files.atomic_write`): a
crash never leaves a half-written file.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import types
import typing
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mpic_drake.files import atomic_write

FORMAT_VERSION = 1


class JsonFile:
    """``to_dict``/``from_dict`` and ``save``/``load`` of a DMP dataclass, driven by its fields.

    A field annotated with a :class:`JsonFile` class, ``X | None`` or ``tuple[X, ...]`` of one
    is written as nested records; any other field as its value (arrays through ``tolist``).
    Reading passes the values to the constructor, whose ``__post_init__`` converts and checks
    them. A field with a default may be absent from a record; extra keys are ignored.
    """

    def to_dict(self) -> dict:
        """A JSON-ready dict (an exact round trip with :meth:`from_dict`)."""
        d = {"type": type(self).__name__, "version": FORMAT_VERSION}
        for f in dataclasses.fields(self):
            d[f.name] = _encode(getattr(self, f.name))
        return d

    @classmethod
    def from_dict(cls, d: dict):
        """Inverse of :meth:`to_dict`.

        Raises:
            ValueError: not a record of this class and format version, a missing field or a
                bad value (named).
        """
        check_type(d, cls.__name__)
        kwargs = {}
        for name, (required, decode) in _decoders(cls).items():
            if name in d:
                kwargs[name] = decode(d[name])
            elif required:
                raise ValueError(f"{cls.__name__} record lacks the field '{name}'")
        return cls(**kwargs)

    def save(self, path) -> None:
        """Writes the object to a JSON file (an exact round trip with :meth:`load`)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path):
        """Reads an object written by :meth:`save` (ValueError naming a bad file or field)."""
        return cls.from_dict(read_json(path))


def _encode(value):
    if isinstance(value, JsonFile):
        return value.to_dict()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple | list):
        return [_encode(v) for v in value]
    return value


@functools.cache
def _decoders(cls) -> dict[str, tuple[bool, Callable]]:
    """``{field: (required, decode)}`` of a :class:`JsonFile` dataclass."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        has_default = (f.default is not dataclasses.MISSING
                       or f.default_factory is not dataclasses.MISSING)
        out[f.name] = (not has_default, _decoder(hints[f.name]))
    return out


def _decoder(hint) -> Callable:
    """How a field annotated ``hint`` is read from its JSON value."""
    if isinstance(hint, type) and issubclass(hint, JsonFile):
        return hint.from_dict
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = (a for a in args if a is not type(None))
        decode = _decoder(inner)
        return lambda v: None if v is None else decode(v)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        decode = _decoder(args[0])
        return lambda v: [decode(x) for x in v]
    if hint is str:
        return str
    return lambda v: v


def check_type(d, expected: str) -> None:
    """Raises ValueError unless ``d`` is a record of type ``expected`` and this format version."""
    if not isinstance(d, dict):
        raise ValueError(f"expected a {expected} record (a JSON object), got {type(d).__name__}")
    if d.get("type") != expected:
        raise ValueError(f"expected a record of type {expected!r}, got {d.get('type')!r}")
    if d.get("version") != FORMAT_VERSION:
        raise ValueError(f"{expected} record has format version {d.get('version')!r}, "
                         f"this library reads {FORMAT_VERSION}")


def write_json(path, d: dict) -> None:
    """Writes ``d`` to ``path`` (indented one space per level) through a temporary file."""
    text = json.dumps(d, indent=1).encode()
    atomic_write(Path(path), lambda f: f.write(text))


def read_json(path) -> dict:
    """The JSON value of the file ``path`` (ValueError naming the file if it is not JSON)."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not a valid JSON DMP file ({e})") from None
