"""File output that never leaves a half-written file behind, and the check that an output path
can be written before any long work starts."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that cannot be written (a ValueError: the command line's bad input)."""


def atomic_write(path: Path, write) -> None:
    """Calls ``write(file_object)`` on a temporary file beside ``path``, then renames it.

    An exception (a KeyboardInterrupt too) while writing removes the temporary file and leaves
    ``path`` as it was. The file gets the permissions a plain ``open`` would give it (the
    process's umask), not the temporary file's owner-only ones.

    Args:
        path: the target file (its folder is created).
        write: ``f -> None``, writes the content to the binary file object ``f``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _umask() -> int:
    """The process's umask (reading it means setting it: it is set back at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda f: f.write(data))


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists."""
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_writable(path, what: str, folder: bool = False) -> None:
    """Raises :class:`OutputPathError` unless ``path`` can be written, creating nothing.

    The path itself may not exist yet (its missing folders are created when it is written):
    then its nearest existing ancestor must be a folder in which a file can be created (tried
    with a temporary file, removed at once, so permissions, read-only file systems and missing
    drives are all found). An existing ``path`` must be a file (a folder if ``folder``).

    Args:
        path: the output file (or folder, when ``folder``).
        what: how the user named it, for the message (``--report``).
        folder: ``path`` is a folder to write files into.
    """
    path = Path(path)
    kind = "folder" if folder else "file"
    if path.exists() and path.is_dir() != folder:
        raise OutputPathError(f"{what} {path}: cannot be written: it is a "
                              f"{'file' if folder else 'folder'}, not a {kind}")
    base = path if folder and path.is_dir() else _nearest_existing(path.parent)
    if not base.is_dir():
        raise OutputPathError(f"{what} {path}: cannot be written: {base} is a file, not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".mpic-drake-check.", dir=base)
    except OSError as e:
        raise OutputPathError(f"{what} {path}: cannot be written: no file can be created in "
                              f"{base} ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(tmp)
