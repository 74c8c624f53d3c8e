"""The JSON file format of the DMP classes (:class:`JsonFile`, the mixin they share).

A record is a JSON object ``{"type": <class name>, "version": 1, <field>: <value>, ...}``
holding the dataclass's fields in declaration order: arrays as nested lists of numbers, a DMP
object inside another as its own record, an absent objective as ``null``. Floats are written
as Python's shortest round-trip repr (17 significant digits at most), so a load of a saved
object is exact. Files are replaced atomically (:func:`mpic_drake.files.atomic_write`): a
crash never leaves a half-written file.

A bad record is a :class:`RecordError` naming the field path inside the record
(``mps[2].pose.position: n_grid must be a whole number in [3, 100001], got 1e12``); a file's
error names the file too. The classes' constructors check sizes before they allocate anything
(:func:`mpic_drake.dmp.dmp.check_sizes`), so a file cannot make a load run out of memory.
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


class RecordError(ValueError):
    """A bad value in a DMP record, with the field path inside the record.

    Attributes:
        path: e.g. ``mps[2].pose.position.n_grid``'s record ``mps[2].pose.position`` (empty
            for the record itself).
        problem: what is wrong.
    """

    def __init__(self, path: str, problem: str):
        self.path, self.problem = path, problem
        super().__init__(f"{path}: {problem}" if path else problem)


def _within(step: str, err: Exception) -> RecordError:
    """``err`` (raised inside the field or list item ``step``) with ``step`` prefixed to its
    path."""
    if isinstance(err, RecordError) and err.path:
        sub = err.path if err.path.startswith("[") else "." + err.path
        return RecordError(step + sub, err.problem)
    problem = err.problem if isinstance(err, RecordError) else str(err)
    return RecordError(step, problem)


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
                try:
                    kwargs[name] = decode(d[name])
                except (ValueError, TypeError) as e:
                    raise _within(name, e) from None
            elif required:
                raise ValueError(f"{cls.__name__} record lacks the field '{name}'")
        return cls(**kwargs)

    def save(self, path) -> None:
        """Writes the object to a JSON file (an exact round trip with :meth:`load`)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path):
        """Reads an object written by :meth:`save`.

        Raises:
            ValueError: naming the file and, for a bad value, the field path in the record.
        """
        d = read_json(path)
        try:
            return cls.from_dict(d)
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path}: {e}") from None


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
        return functools.partial(_decode_list, _decoder(args[0]))
    if hint is str:
        return str
    return lambda v: v


def _decode_list(decode: Callable, v) -> list:
    """The items of the JSON list ``v``, each decoded (errors name the 0-based item)."""
    if not isinstance(v, list):
        raise ValueError(f"expected a list, got {type(v).__name__}")
    out = []
    for i, x in enumerate(v):
        try:
            out.append(decode(x))
        except (ValueError, TypeError) as e:
            raise _within(f"[{i}]", e) from None
    return out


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
