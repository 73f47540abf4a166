"""Atomic file writes and reproducible ``.npz`` archives.

Every writer of the package (models, checkpoints, run state, metrics, cached vocabularies, the
experiments' results) goes through :func:`atomic_write`: the content goes to a temporary file in
the destination folder, then ``os.replace`` puts it in place. The file is created like any
ordinary one: its mode is ``0o666`` less the process's umask (``0o644`` under ``022``).

:func:`write_npz` writes archives that :func:`numpy.load` reads, with every zip entry stamped
with one fixed date: the same arrays give the same bytes, whenever they are written.
:func:`read_npz` reads one back, refusing what is not such an archive with a one-line error.
Depends on nothing in ``rljc_jax``.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import secrets
import struct
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

__all__ = [
    "atomic_write",
    "write_json",
    "write_npz",
    "read_npz",
    "checksum",
    "check_writable",
    "ZIP_DATE_TIME",
]

ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)
"""The date of every entry :func:`write_npz` writes (the earliest a zip entry can hold)."""


def _write_error(path: Path, e: OSError) -> OSError:
    """A one-line ``OSError`` (of ``e``'s kind) naming the file the caller asked for."""
    if isinstance(e, (FileExistsError, NotADirectoryError)):
        blocking = next((p for p in reversed(path.parents) if p.exists() and not p.is_dir()), None)
        if blocking is not None:
            return NotADirectoryError(f"cannot write {path}: {blocking} is not a folder")
    if isinstance(e, IsADirectoryError) or path.is_dir():
        return IsADirectoryError(f"cannot write {path}: it is a folder")
    return type(e)(f"cannot write {path}: {e.strerror or e}")


def _create(folder: Path, name: str) -> tuple[int, Path]:
    """A new temporary file in ``folder`` (its mode from the umask, as ``open`` gives)."""
    for _ in range(100):
        tmp = folder / f".{name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(folder))


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success it replaces ``path`` atomically.

    The destination folder is created when missing; the file's mode follows the umask. On an
    exception the temporary file is removed and ``path`` is left as it was. A folder that
    cannot be made or written raises a one-line ``OSError`` naming ``path``.
    """
    path = Path(os.fspath(path))
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = _create(path.parent, path.name)
        with os.fdopen(fd, mode) as f:
            yield f
        os.replace(tmp, path)
    except OSError as e:
        raise _write_error(path, e) from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.remove(tmp)


def write_json(path, obj) -> None:
    """``obj`` as indented JSON (atomic)."""
    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def write_npz(path, **arrays) -> None:
    """The arrays as an uncompressed ``.npz`` (atomic), as ``np.savez`` writes it but with
    every entry dated :data:`ZIP_DATE_TIME`: the same arrays, the same bytes. No pickles."""
    with atomic_write(path, "wb") as f:
        with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
            for name, value in arrays.items():
                entry = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_DATE_TIME)
                entry.create_system = 3  # unix, whatever the platform
                entry.external_attr = 0o644 << 16
                with archive.open(entry, "w", force_zip64=True) as out:
                    np.lib.format.write_array(out, np.asanyarray(value), allow_pickle=False)


_UNREADABLE = (
    OSError, ValueError, EOFError, KeyError, RuntimeError, NotImplementedError, struct.error,
    zipfile.BadZipFile, zlib.error,
)  # fmt: skip  # what NumPy and zipfile raise on bytes that are not an archive


def read_npz(path, what: str = "npz archive") -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` at ``path`` (no pickles).

    Raises, with a one-line message naming ``path``: ``FileNotFoundError`` where there is no
    such file, ``IsADirectoryError`` for a folder, ``PermissionError``, and ``ValueError``
    (``"<path>: not a readable <what>"``) for anything that is not a complete archive of arrays.
    """
    path = Path(os.fspath(path))
    if path.is_dir():
        raise IsADirectoryError(f"{path}: a folder, not a {what}")
    try:
        with open(path, "rb") as f:
            if f.read(4) != b"PK\x03\x04":  # a zip archive's first entry
                raise ValueError("not a zip archive")
            f.seek(0)
            with np.load(f, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
    except (FileNotFoundError, NotADirectoryError):
        raise FileNotFoundError(f"{path}: no such file") from None
    except PermissionError:
        raise PermissionError(f"{path}: permission denied") from None
    except _UNREADABLE:
        raise ValueError(f"{path}: not a readable {what}") from None


def checksum(arrays: dict) -> str:
    """SHA-256 of the arrays' names, dtypes, shapes and bytes (in name order)."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def check_writable(folder) -> Path:
    """Create ``folder`` if needed and check that files can be written there.

    Raises ``ValueError`` with a one-line message otherwise (no traceback needed by callers).
    """
    folder = Path(os.fspath(folder))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test."):
            pass
    except OSError as e:
        raise ValueError(f"cannot write to {folder}: {e.strerror or e}") from None
    return folder
