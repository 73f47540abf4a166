"""Atomic file writes: a file is either the old one or the complete new one, never half written.

Every writer of the package (models, checkpoints, run state, metrics, cached vocabularies, the
experiments' results) goes through :func:`atomic_write`: the content goes to a temporary file in
the destination folder, then ``os.replace`` puts it in place. Depends on nothing in ``rljc_jax``.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

__all__ = ["atomic_write", "write_json", "write_npz", "check_writable"]


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success it replaces ``path`` atomically.

    The destination folder is created when missing. On an exception the temporary file is
    removed and ``path`` is left as it was.
    """
    path = Path(os.fspath(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path, obj) -> None:
    """``obj`` as indented JSON (atomic)."""
    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def write_npz(path, **arrays) -> None:
    """``np.savez`` of ``arrays`` (atomic)."""
    with atomic_write(path, "wb") as f:
        np.savez(f, **arrays)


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
        raise ValueError(f"cannot write to {folder}: {e.strerror or e}") from e
    return folder
