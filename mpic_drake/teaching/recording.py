"""Demonstration files: the in-memory :class:`Demonstration`, its ``.npz`` format and a CSV import.

A demonstration is what the kinesthetic teacher (or a worker on a real robot) leaves behind
(docs/architecture.md §5, paper §III): time-stamped joint positions and velocities, the TCP pose
and the F/T wrench, plus metadata. Writers never leave a half-written file
(:func:`mpic_drake.files.atomic_write`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpic_drake.files import atomic_write

FORMAT = "mpic_drake.demonstration/1"
NQ = 7

#: Metadata every demonstration carries (the readers fill defaults for CSV logs that lack some);
#: ``scenario`` is the name of the showcase it was taught for.
REQUIRED_METADATA = ("format", "robot", "tool", "frames", "units", "sample_rate_hz", "scenario",
                     "seed")

#: Default frames and units, written into every file (docs/architecture.md §3).
DEFAULT_FRAMES = {
    "world": "W, robot base (panda_link0)",
    "tcp": "T, tool centre point at the tool tip",
    "tcp_pose": "X_WT as [x, y, z, qw, qx, qy, qz]",
    "wrench": "wrench the robot exerts on the environment, at T, world axes",
}
DEFAULT_UNITS = {"t": "s", "q": "rad", "v": "rad/s", "tcp_pose": "m, unit quaternion",
                 "wrench": "N, Nm"}

# name -> number of columns of each required field (in file order).
_FIELDS = {"q": NQ, "v": NQ, "tcp_pose": 7, "wrench": 6}
# name -> the CSV names of its columns (csv_log.CSV_COLUMNS), for the messages.
_COLUMN_NAMES = {"t": ["t"], "q": [f"q{i}" for i in range(1, NQ + 1)],
                 "v": [f"v{i}" for i in range(1, NQ + 1)],
                 "tcp_pose": ["x", "y", "z", "qw", "qx", "qy", "qz"],
                 "wrench": ["fx", "fy", "fz", "mx", "my", "mz"]}

#: Tolerance on ``| ||quat|| - 1 |`` accepted by the readers (CSV logs print few digits).
QUAT_NORM_TOL = 1e-3


class DemonstrationError(ValueError):
    """A demonstration (file or arrays) is malformed; the message names the field and file.

    Samples are named by their row, counted from 1 (the data row of a CSV file, the sample
    index + 1 of an ``.npz`` array: ``row 4``), columns by their CSV name (``v4``), lines of a
    file by their line number; numbers are written plainly (``0.05``, not ``np.float64(0.05)``).
    """


@dataclass(frozen=True)
class Demonstration:
    """One recorded demonstration (validated on construction).

    Attributes:
        t: (K,) sample times (s), strictly increasing.
        q: (K, 7) joint positions (rad).
        v: (K, 7) joint velocities (rad/s).
        tcp_pose: (K, 7) TCP pose ``[x, y, z, qw, qx, qy, qz]`` in world.
        wrench: (K, 6) F/T wrench, docs/architecture.md §3 convention.
        metadata: robot, tool, frames, units, sample rate, scenario, seed, ... (JSON-able).
        channels: optional extra signals, each of shape (K, ...) (e.g. simulation truth).
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tcp_pose: np.ndarray
    wrench: np.ndarray
    metadata: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)

    def __post_init__(self):
        arrays = {"t": self.t, "q": self.q, "v": self.v, "tcp_pose": self.tcp_pose,
                  "wrench": self.wrench}
        checked = validate_arrays(arrays, self.channels, source="demonstration")
        for name, a in checked[0].items():
            object.__setattr__(self, name, a)
        object.__setattr__(self, "channels", checked[1])
        meta = dict(self.metadata)
        meta.setdefault("format", FORMAT)
        meta.setdefault("frames", dict(DEFAULT_FRAMES))
        meta.setdefault("units", dict(DEFAULT_UNITS))
        if "sample_rate_hz" not in meta:
            meta["sample_rate_hz"] = float(1.0 / np.median(np.diff(self.t)))
        for key in ("robot", "tool", "scenario", "seed"):
            meta.setdefault(key, None)
        try:
            json.dumps(meta)
        except TypeError as e:
            raise DemonstrationError(
                f"demonstration: metadata is not JSON-serialisable ({e})") from e
        object.__setattr__(self, "metadata", meta)

    @property
    def num_samples(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def position(self) -> np.ndarray:
        """(K, 3) TCP position in world."""
        return self.tcp_pose[:, :3]

    @property
    def quaternion(self) -> np.ndarray:
        """(K, 4) TCP orientation ``(w, x, y, z)`` in world."""
        return self.tcp_pose[:, 3:]

    def slice(self, i0: int, i1: int) -> Demonstration:
        """Returns samples ``i0 .. i1 - 1`` as a new demonstration (times kept absolute)."""
        if not 0 <= i0 < i1 <= self.num_samples or i1 - i0 < 2:
            raise ValueError(f"slice [{i0}, {i1}) of a {self.num_samples}-sample demonstration "
                             "must hold at least two samples")
        ch = {k: a[i0:i1] for k, a in self.channels.items()}
        return Demonstration(self.t[i0:i1], self.q[i0:i1], self.v[i0:i1], self.tcp_pose[i0:i1],
                             self.wrench[i0:i1], dict(self.metadata), ch)


def check_increasing(t: np.ndarray, what: str) -> None:
    """Raises a DemonstrationError naming ``what`` and the 1-based rows where the time ``t``
    does not increase strictly."""
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise DemonstrationError(
            f"{what} must increase strictly; row {i + 2} has {float(t[i + 1])!r} "
            f"after {float(t[i])!r} in row {i + 1}")


def validate_arrays(arrays: dict, channels: dict, source: str) -> tuple[dict, dict]:
    """Checks shapes, finiteness, monotonic time and unit quaternions; returns float copies.

    Args:
        arrays: ``t``, ``q``, ``v``, ``tcp_pose`` and ``wrench``.
        channels: the extra signals.
        source: the file (or "demonstration"), for the messages.

    Returns:
        The checked float copies of ``arrays`` and of ``channels``.

    Raises:
        DemonstrationError: naming the field and the sample.
    """
    out = {}
    t = _as_float(arrays["t"], "t", source)
    if t.ndim != 1:
        raise DemonstrationError(f"{source}: field 't' must have shape (K,), got {t.shape}")
    k = len(t)
    if k < 2:
        raise DemonstrationError(f"{source}: field 't' holds {k} samples, need at least 2")
    out["t"] = t
    for name, n in _FIELDS.items():
        a = _as_float(arrays[name], name, source)
        if a.shape != (k, n):
            raise DemonstrationError(
                f"{source}: field '{name}' must have shape ({k}, {n}), got {a.shape}")
        out[name] = a
    for name, a in out.items():
        bad = ~np.isfinite(a)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            col = "" if a.ndim == 1 else f" (column {_COLUMN_NAMES[name][np.argwhere(bad)[0][1]]})"
            raise DemonstrationError(
                f"{source}: field '{name}'{col} has a non-finite value ({float(a[bad][0])}) at "
                f"row {row + 1}")
    check_increasing(t, f"{source}: field 't'")
    norms = np.linalg.norm(out["tcp_pose"][:, 3:], axis=1)
    err = np.abs(norms - 1.0)
    if np.any(err > QUAT_NORM_TOL):
        i = int(np.argmax(err))
        raise DemonstrationError(
            f"{source}: field 'tcp_pose' columns qw, qx, qy, qz must be a unit quaternion; "
            f"row {i + 1} has norm {float(norms[i]):.6g}")
    ch_out = {}
    for name, a in dict(channels).items():
        a = _as_float(a, f"channel_{name}", source)
        if a.ndim < 1 or a.shape[0] != k:
            raise DemonstrationError(
                f"{source}: channel '{name}' must have {k} rows (one per sample), got shape "
                f"{a.shape}")
        if not np.all(np.isfinite(a)):
            raise DemonstrationError(f"{source}: channel '{name}' has non-finite values")
        ch_out[str(name)] = a
    return out, ch_out


def _as_float(a, name: str, source: str) -> np.ndarray:
    """A float copy of field ``name``; a non-numeric array is a :class:`DemonstrationError`."""
    try:
        return np.array(a, dtype=float)
    except (TypeError, ValueError):
        dtype = getattr(a, "dtype", type(a).__name__)
        raise DemonstrationError(f"{source}: field '{name}' is not numeric (dtype {dtype})") \
            from None


# ------------------------------------------------------------------------------------------------
# npz
# ------------------------------------------------------------------------------------------------


def save_npz(demo: Demonstration, path) -> Path:
    """Writes ``demo`` to ``path`` in the ``.npz`` format (atomically).

    Format ``mpic_drake.demonstration/1``, one array per key:

    =============  =========  ======================================================================
    key            shape      content
    =============  =========  ======================================================================
    ``t``          (K,)       time (s), strictly increasing
    ``q``          (K, 7)     joint positions (rad)
    ``v``          (K, 7)     joint velocities (rad/s)
    ``tcp_pose``   (K, 7)     TCP pose in world ``[x, y, z, qw, qx, qy, qz]`` (m, unit quaternion)
    ``wrench``     (K, 6)     F/T wrench ``[f_x, f_y, f_z, m_x, m_y, m_z]`` (N, Nm): the wrench the
                              robot exerts on the environment, world axes, at the TCP
                              (docs/architecture.md §3; pressing down on the board: ``f_z < 0``)
    ``metadata``   ()         JSON text: see :data:`REQUIRED_METADATA`
    ``channel_*``  (K, ...)   optional extra signals (simulation truth such as the contact force)
    =============  =========  ======================================================================

    Args:
        demo: the demonstration.
        path: target file; written exactly there (no extension is appended).

    Returns:
        The path written.
    """
    path = Path(path)
    payload = {"t": demo.t, "q": demo.q, "v": demo.v, "tcp_pose": demo.tcp_pose,
               "wrench": demo.wrench, "metadata": np.array(json.dumps(demo.metadata))}
    for name, a in demo.channels.items():
        payload[f"channel_{name}"] = a
    atomic_write(path, lambda f: np.savez(f, **payload))
    return path


def load_npz(path) -> Demonstration:
    """Reads and validates a ``.npz`` demonstration.

    Args:
        path: the file.

    Returns:
        The :class:`Demonstration`.

    Raises:
        DemonstrationError: missing or malformed fields, named with the file.
        FileNotFoundError: no such file.
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except Exception as e:  # zipfile / pickle errors: not an npz at all
        raise DemonstrationError(f"{path}: not a readable .npz file ({e})") from e
    with data:
        keys = set(data.files)
        missing = [k for k in ("t", *_FIELDS, "metadata") if k not in keys]
        if missing:
            raise DemonstrationError(f"{path}: missing field(s) {', '.join(missing)}")
        try:
            meta = json.loads(str(_npz_array(data, "metadata", path)))
        except json.JSONDecodeError as e:
            raise DemonstrationError(f"{path}: field 'metadata' is not JSON ({e})") from e
        if not isinstance(meta, dict):
            raise DemonstrationError(f"{path}: field 'metadata' must be a JSON object")
        fmt = meta.get("format")
        if fmt != FORMAT:
            raise DemonstrationError(f"{path}: metadata 'format' is {fmt!r}, expected {FORMAT!r}")
        missing_meta = [k for k in REQUIRED_METADATA if k not in meta]
        if missing_meta:
            raise DemonstrationError(f"{path}: metadata lacks {', '.join(missing_meta)}")
        arrays = {k: _npz_array(data, k, path) for k in ("t", *_FIELDS)}
        channels = {k[len("channel_"):]: _npz_array(data, k, path) for k in data.files
                    if k.startswith("channel_")}
    checked, ch = validate_arrays(arrays, channels, source=str(path))
    return Demonstration(metadata=meta, channels=ch, **checked)


def _npz_array(data, key: str, path: Path) -> np.ndarray:
    """``data[key]``; an array of Python objects (read only with pickle) is a one-line error."""
    try:
        return data[key]
    except ValueError:  # numpy: "Object arrays cannot be loaded when allow_pickle=False"
        fix = ("JSON text (numpy.array(json.dumps(metadata)))" if key == "metadata"
               else "a plain numeric array (numpy.asarray(x, dtype=float))")
        raise DemonstrationError(f"{path}: field '{key}' is an array of Python objects (dtype "
                                 f"object), which is not read (no pickle); save it as {fix}") \
            from None


def load(path, **csv_options) -> Demonstration:
    """Reads a demonstration from ``.npz`` or ``.csv`` (by extension).

    Args:
        path: the file.
        **csv_options: passed to :func:`~mpic_drake.teaching.csv_log.read_csv` for CSV files.

    Returns:
        The :class:`Demonstration`.
    """
    path = Path(path)
    if path.suffix.lower() == ".csv":
        from mpic_drake.teaching.csv_log import read_csv  # csv_log builds on this module

        return read_csv(path, **csv_options)
    if path.suffix.lower() == ".npz":
        return load_npz(path)
    raise DemonstrationError(f"{path}: unknown demonstration file type {path.suffix!r} "
                             "(expected .npz or .csv)")
