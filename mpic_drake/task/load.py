"""Task files (docs/architecture.md §4.2): loading and saving.

Files are loaded with ``pydrake.common.yaml.yaml_load_typed`` and saved with ``yaml_dump_typed``
(load, save, load gives an equal :class:`~mpic_drake.task.schema.Task`). Every error -- unknown
key, wrong type, wrong length, bad value, spans that overlap or leave a gap -- is a
:class:`~mpic_drake.task.validation.TaskFileError` that names the file, the field path
(``skills[1].mps[0].strategy.Q_p[2]``) and the value.

A file passes three checks, each raising at its first error:

1. the raw YAML against the dataclasses' field types (:func:`_check_schema`).
   ``yaml_load_typed`` rejects unknown keys and most wrong scalar types too, but its messages
   name the field without its path (``The fields ['Qp'] were unknown to the schema``), and it
   converts where a file is wrong: a string where a list is expected becomes the list of its
   characters (``tool_axes: xyz`` loads as ``[x, y, z]``), quoted numbers and booleans
   (``"2.5"``, ``"true"``) load as numbers and booleans, and a scalar or null where a mapping
   is expected fails with a bare ``AssertionError``;
2. ``yaml_load_typed`` itself, which builds the dataclasses;
3. the values (:func:`~mpic_drake.task.validation.validate_task`).
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from pathlib import Path
from typing import TYPE_CHECKING

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from mpic_drake.files import atomic_write
from mpic_drake.task.schema import MP, SPAN_TOLERANCE, Task
from mpic_drake.task.validation import TaskFileError, validate_task

if TYPE_CHECKING:
    from mpic_drake.dmp.task_dmps import TaskDmps

__all__ = ["TaskFileError", "check_trained_dmps", "dumps_task", "load_task", "loads_task",
           "save_task", "validate_task"]

# The DMP channel each objective flag needs (MpDmps fields).
_CHANNELS = ("joint", "pose", "wrench")


def load_task(path: str | Path) -> Task:
    """Loads and validates a task file.

    Args:
        path: the YAML file.

    Returns:
        The validated :class:`Task`.

    Raises:
        TaskFileError: missing, empty or non-YAML file, schema or value error.
    """
    source = str(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise TaskFileError(source, "", "no such file", show_value=False) from None
    except (OSError, UnicodeDecodeError) as e:
        raise TaskFileError(source, "", f"cannot read the file: {e}", show_value=False) from None
    return loads_task(text, source)


def loads_task(text: str, source: str = "<string>") -> Task:
    """Loads and validates a task from YAML text (see :func:`load_task`)."""
    if not text.strip():
        raise TaskFileError(source, "", "the file is empty", show_value=False)
    try:
        raw = _raw_yaml(text)
    except Exception as e:  # the YAML parser's errors: no common base class to name
        first = [line.strip() for line in str(e).strip().splitlines() if line.strip()]
        raise TaskFileError(source, "", "not valid YAML: " + " ".join(first[:4]),
                            show_value=False) from None
    if raw is None:
        raise TaskFileError(source, "", "the file holds no YAML document", show_value=False)
    _check_schema(raw, Task, "", source)
    try:
        task = yaml_load_typed(schema=Task, data=text)
    except Exception as e:  # pragma: no cover - the schema check above accepts only loadable
        raise TaskFileError(source, "", f"cannot load: {e}", show_value=False) from None
    return validate_task(task, source)


def dumps_task(task: Task) -> str:
    """The task as YAML text (``yaml_dump_typed``)."""
    return yaml_dump_typed(task)


def save_task(task: Task, path: str | Path) -> None:
    """Validates the task and writes it as YAML; :func:`load_task` reads it back equal.

    Raises:
        TaskFileError: the task does not validate (nothing is written).
    """
    validate_task(task, str(path))
    text = dumps_task(task)
    atomic_write(Path(path), lambda f: f.write(text.encode()))


class _RawLoader(yaml.SafeLoader):
    """PyYAML's safe loader (as ``pydrake.common.yaml.yaml_load`` uses it) that also reads a
    plain exponent number without a point (``1e9``, ``-2E-3``) as a float, as YAML 1.2 and
    ``yaml_load_typed`` do; PyYAML's YAML 1.1 rules would make it a string, which the schema
    check would reject as "expected float". Quoted numbers stay strings."""


_RawLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def _raw_yaml(text: str):
    """The untyped YAML data of ``text``; root keys starting with ``_`` (anchors, templates)
    are dropped, as ``yaml_load`` drops them."""
    raw = yaml.load(text, Loader=_RawLoader)
    if isinstance(raw, dict):
        raw = {k: v for k, v in raw.items() if not str(k).startswith("_")}
    return raw


def check_trained_dmps(task: Task, dmps: TaskDmps, task_source: str | Path,
                       dmp_source: str | Path) -> None:
    """Checks that a trained task's DMPs fit the task (``mpic-drake run`` loads both).

    The DMP file must hold one entry per MP, with the task's MP boundaries (eq. (12)) and, for
    every MP trained on a segment, the DMP of each objective the MP tracks: ``joint``, ``pose``
    and ``wrench`` of its :class:`~mpic_drake.task.schema.Objective` need those fields of its
    :class:`~mpic_drake.dmp.task_dmps.MpDmps` (without one the reference would silently drop
    that objective from the cost (11)). A generated MP (``segment: null``) carries a
    placeholder that the run replaces; an entry's name, where it has one, must be the MP's.

    Args:
        task: the (validated) trained task.
        dmps: the DMPs loaded from its ``dmp_file``.
        task_source, dmp_source: the two files, for the messages.

    Raises:
        TaskFileError: naming the task file, the field, the MP and the DMP file.
    """
    src, dmp = str(task_source), str(dmp_source)
    mps = task.mps()
    if dmps.num_mps != len(mps):
        raise TaskFileError(src, "dmp_file", f"{dmp} holds the DMPs of {dmps.num_mps} MP(s), "
                            f"the task has {len(mps)}", dmp)
    paths = [f"skills[{k}].mps[{j}]" for k, skill in enumerate(task.skills)
             for j in range(len(skill.mps))]
    for i, (mp, entry, path) in enumerate(zip(mps, dmps.mps, paths, strict=True)):
        if entry.name and entry.name != mp.name:
            raise TaskFileError(src, f"{path}.name", f"{dmp} holds MP {i + 1}'s DMPs under the "
                                f"name '{entry.name}': not this task's DMPs", mp.name, mp=mp.name)
        end = float(dmps.boundaries[i + 1])
        if abs(mp.span[1] - end) > SPAN_TOLERANCE:
            raise TaskFileError(src, f"{path}.span[1]", f"the MP ends at s = {end} in {dmp}",
                                float(mp.span[1]), mp=mp.name)
        if mp.objective.segment is None:
            continue
        for channel in _CHANNELS:
            if getattr(mp.objective, channel) and getattr(entry, channel) is None:
                raise TaskFileError(src, f"{path}.objective.{channel}", f"the MP tracks its "
                                    f"{channel} but {dmp} has no {channel} DMP for it (retrain "
                                    f"the task: mpic-drake train)", True, mp=mp.name)


def _unwrap_optional(tp):
    """Returns (inner type, True) for ``X | None``, else (tp, False)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _check_schema(value, tp, path: str, source: str, mp: str | None = None) -> None:
    """Checks raw YAML data against a schema type, raising path-named TaskFileErrors (with the
    name of the MP ``mp`` the field belongs to)."""
    tp, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return
        raise TaskFileError(source, path or "<root>", "must not be empty (null)", value, mp=mp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise TaskFileError(source, path or "<root>",
                                f"expected a mapping of {tp.__name__} fields", value, mp=mp)
        if tp is MP and isinstance(value.get("name"), str):
            mp = value["name"] or None
        hints = typing.get_type_hints(tp)
        known = [f.name for f in dataclasses.fields(tp)]
        for key, item in value.items():
            sub = f"{path}.{key}" if path else str(key)
            if key not in known:
                raise TaskFileError(source, sub, f"unknown key for {tp.__name__} (known keys: "
                                    f"{', '.join(known)})", key, mp=mp)
            _check_schema(item, hints[key], sub, source, mp)
        return
    if typing.get_origin(tp) is list:
        if not isinstance(value, list):
            raise TaskFileError(source, path, "expected a list", value, mp=mp)
        (item_tp,) = typing.get_args(tp)
        for i, item in enumerate(value):
            _check_schema(item, item_tp, f"{path}[{i}]", source, mp)
        return
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif tp is str:
        ok = isinstance(value, str)
    else:  # pragma: no cover - the schema uses only the types above
        raise TypeError(f"unsupported schema type {tp}")
    if not ok:
        raise TaskFileError(source, path, f"expected {tp.__name__}", value, mp=mp)
