"""CSV logs as demonstrations: the import of a robot's log (a real Panda's) and the CSV export.

The layout is in :func:`read_csv`; :func:`save_csv` writes it with every number exact, so a
demonstration survives the round trip (docs/architecture.md §5).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from mpic_drake.files import atomic_write
from mpic_drake.teaching.recording import (
    FORMAT,
    NQ,
    QUAT_NORM_TOL,
    Demonstration,
    DemonstrationError,
    check_increasing,
    validate_arrays,
)

#: CSV column names of the required fields, in order.
CSV_COLUMNS = (["t"] + [f"q{i}" for i in range(1, NQ + 1)] + [f"v{i}" for i in range(1, NQ + 1)]
               + ["x", "y", "z", "qw", "qx", "qy", "qz"] + ["fx", "fy", "fz", "mx", "my", "mz"])
_CSV_FIELD_COLUMNS = {
    "q": CSV_COLUMNS[1:8], "v": CSV_COLUMNS[8:15], "tcp_pose": CSV_COLUMNS[15:22],
    "wrench": CSV_COLUMNS[22:28],
}


def save_csv(demo: Demonstration, path) -> Path:
    """Writes ``demo`` as CSV (:data:`CSV_COLUMNS`, then 1-D channels), metadata as comments.

    Values are written with ``repr`` precision, so :func:`read_csv` returns the same numbers.

    Args:
        demo: the demonstration.
        path: target file.

    Returns:
        The path written.
    """
    path = Path(path)
    extra = [k for k, a in demo.channels.items() if a.ndim == 1]
    buf = io.StringIO()
    for key, value in demo.metadata.items():
        buf.write(f"# {key}: {json.dumps(value)}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS + extra)
    table = np.column_stack([demo.t, demo.q, demo.v, demo.tcp_pose, demo.wrench]
                            + [demo.channels[k] for k in extra])
    for row in table:
        w.writerow([repr(float(x)) for x in row])
    data = buf.getvalue().encode()
    atomic_write(path, lambda f: f.write(data))
    return path


def read_csv(path, columns: dict | None = None, wrench_sign: float = 1.0,
             metadata: dict | None = None) -> Demonstration:
    """Reads and validates a CSV demonstration (for example a log of a real Panda).

    One header row naming the columns, one row per sample, comma separated; lines starting with
    ``#`` before the header carry metadata as ``# key: <JSON value>`` (plain text values are read
    as strings). Required columns (:data:`CSV_COLUMNS`)::

        t, q1..q7, v1..v7, x, y, z, qw, qx, qy, qz, fx, fy, fz, mx, my, mz

    Further columns become channels. A log with other column names (for example a libfranka log
    with ``O_F_ext_hat_K_0``) maps them with ``columns={"fx": "O_F_ext_hat_K_0", ...}``; a log
    whose wrench is the one acting *on* the robot passes ``wrench_sign=-1``.

    Args:
        path: the CSV file.
        columns: optional map from the standard column names (:data:`CSV_COLUMNS`) to the
            names used in this file.
        wrench_sign: +1 if the file's wrench is the one the robot exerts on the environment
            (docs/architecture.md §3), -1 if it is the wrench acting on the robot.
        metadata: entries that override or complete the file's ``# key: value`` lines.

    Returns:
        The :class:`Demonstration`.

    Raises:
        DemonstrationError: a missing column, a non-numeric or non-finite value (the column and
            the data row, counted from 1, are named), non-increasing time, a non-unit
            quaternion.
    """
    path = Path(path)
    columns = _csv_column_names(columns, wrench_sign)
    meta, header, rows = _read_csv_table(path)
    arrays, channels = _csv_arrays(path, header, rows, columns)
    arrays["wrench"] = arrays["wrench"] * float(wrench_sign)
    _check_csv_quaternions(path, arrays["tcp_pose"], columns)
    _check_csv_time(path, arrays["t"], columns["t"])
    meta.update(metadata or {})
    meta.setdefault("format", FORMAT)
    meta.setdefault("source", str(path))
    checked, ch = validate_arrays(arrays, channels, source=str(path))
    return Demonstration(metadata=meta, channels=ch, **checked)


def _csv_column_names(columns: dict | None, wrench_sign: float) -> dict[str, str]:
    """Every standard column name -> its name in the file (checks :func:`read_csv`'s options)."""
    if wrench_sign not in (1, -1, 1.0, -1.0):
        raise ValueError(f"wrench_sign must be +1 or -1, got {wrench_sign!r}")
    columns = dict(columns or {})
    unknown = set(columns) - set(CSV_COLUMNS)
    if unknown:
        raise ValueError(f"columns: unknown standard column(s) {sorted(unknown)}; "
                         f"known: {', '.join(CSV_COLUMNS)}")
    return {c: columns.get(c, c) for c in CSV_COLUMNS}


def _read_csv_table(path: Path) -> tuple[dict, list[str], list[list[str]]]:
    """The ``# key: value`` metadata before the header, the header and the data rows (cells)."""
    meta: dict = {}
    rows: list[list[str]] = []
    header: list[str] | None = None
    with open(path, newline="") as f:
        for line_no, line in enumerate(f, start=1):
            if header is None and line.startswith("#"):
                _read_csv_comment(line, meta)
                continue
            if not line.strip():
                continue
            cells = [c.strip() for c in next(csv.reader([line]))]
            if header is None:
                header = cells
            elif len(cells) != len(header):
                raise DemonstrationError(f"{path}: line {line_no} has {len(cells)} values, the "
                                         f"header names {len(header)} columns")
            else:
                rows.append(cells)
    if header is None:
        raise DemonstrationError(f"{path}: no header row")
    return meta, header, rows


def _read_csv_comment(line: str, meta: dict) -> None:
    """Adds a ``# key: <JSON value>`` line to ``meta`` (plain text is kept as a string)."""
    key, sep, value = line[1:].partition(":")
    if not sep:
        return
    value = value.strip()
    try:
        meta[key.strip()] = json.loads(value)
    except json.JSONDecodeError:
        meta[key.strip()] = value


def _csv_arrays(path: Path, header: list[str], rows: list[list[str]],
                columns: dict[str, str]) -> tuple[dict, dict]:
    """The required fields (as in the file, wrench sign not applied) and the other columns."""
    index = {name: i for i, name in enumerate(header)}
    missing = [columns[c] for c in CSV_COLUMNS if columns[c] not in index]
    if missing:
        raise DemonstrationError(f"{path}: missing column(s) {', '.join(missing)}")

    def column(name: str) -> np.ndarray:
        return _csv_column(path, name, [cells[index[name]] for cells in rows])

    arrays = {"t": column(columns["t"])}
    for field_name, cols in _CSV_FIELD_COLUMNS.items():
        arrays[field_name] = np.column_stack([column(columns[c]) for c in cols])
    used = set(columns.values())
    channels = {name: column(name) for name in header if name not in used}
    return arrays, channels


def _csv_column(path: Path, name: str, cells: list[str]) -> np.ndarray:
    """The numbers of column ``name``; the first bad cell is named by its row (from 1)."""
    out = np.empty(len(cells))
    for r, cell in enumerate(cells):
        try:
            out[r] = float(cell)
        except ValueError:
            raise DemonstrationError(
                f"{path}: column '{name}' row {r + 1}: {cell!r} is not a number") from None
        if not math.isfinite(out[r]):
            raise DemonstrationError(
                f"{path}: column '{name}' row {r + 1}: non-finite value {cell!r}")
    return out


def _check_csv_quaternions(path: Path, tcp_pose: np.ndarray, columns: dict[str, str]) -> None:
    norms = np.linalg.norm(tcp_pose[:, 3:], axis=1)
    if np.any(np.abs(norms - 1.0) > QUAT_NORM_TOL):
        i = int(np.argmax(np.abs(norms - 1.0)))
        names = ", ".join(columns[c] for c in ("qw", "qx", "qy", "qz"))
        raise DemonstrationError(f"{path}: columns {names} must form a unit quaternion; row "
                                 f"{i + 1} has norm {norms[i]:.6g}")


def _check_csv_time(path: Path, t: np.ndarray, name: str) -> None:
    check_increasing(t, f"{path}: column '{name}'")
