"""Where rljc-jax keeps its caches, and JAX's persistent compilation cache.

``$RLJC_CACHE_DIR`` if set, else ``~/.cache/rljc_jax``: the SIFT vocabulary (``vision``) and,
when enabled, compiled XLA executables (``xla/``). A fit compiles a dozen kernels (about 6 s on
a 2-core CPU for the maze's 10k interactions); with the persistent cache a second process
reuses them (``make train`` 43.6 s -> 23.8 s on the development machine).
"""

from __future__ import annotations

import gc
import os
from pathlib import Path

import jax

__all__ = ["cache_dir", "enable_compilation_cache", "memory_mappings", "release_compiled"]

NO_CACHE_ENV = "RLJC_NO_COMPILE_CACHE"


def cache_dir() -> Path:
    """``$RLJC_CACHE_DIR`` if set, else ``~/.cache/rljc_jax``."""
    env = os.environ.get("RLJC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "rljc_jax"


def enable_compilation_cache(path=None) -> Path | None:
    """Persist every XLA compilation under ``path`` (default ``cache_dir() / "xla"``).

    A process-wide JAX setting, so scripts call it, not the library, and before their first
    compilation: JAX opens the cache once, so a later call with another folder has no effect.
    Entries are keyed by the program, the JAX version and the flags, so a stale entry is never
    reused. The folder is not size-bounded (JAX's LRU bound needs the ``filelock`` package, not a
    dependency): the default maze run stores about 5 MB; delete the folder to clear it. Returns
    the folder, or None when ``$RLJC_NO_COMPILE_CACHE`` is set (then nothing changes).
    """
    if os.environ.get(NO_CACHE_ENV):
        return None
    folder = Path(path) if path is not None else cache_dir() / "xla"
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


def memory_mappings() -> tuple[int, int] | None:
    """``(mappings in use, the kernel's cap vm.max_map_count)`` of this process; None where
    ``/proc`` does not say (not Linux)."""
    try:
        with open("/proc/self/maps") as f:
            used = sum(1 for _ in f)
        return used, int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return None


def release_compiled(if_above: float | None = None) -> bool:
    """Drop every compiled executable JAX holds in memory (the next call recompiles, or reads
    the persistent cache when it is enabled); with ``if_above`` (a fraction), only when the
    process uses more than that fraction of its memory mappings. Returns whether it dropped.

    On the CPU each executable keeps about a dozen memory mappings of JIT code alive for as long
    as a jit cache holds it, and Linux caps a process at ``vm.max_map_count`` (65,530 by
    default): the test suite reached 65,445 in one process and XLA's compiler segfaulted on the
    next compilation. Long sweeps call ``release_compiled(if_above=0.5)`` between runs (their
    warm timings stay warm until then); arrays are not touched.
    """
    if if_above is not None:
        if (
            isinstance(if_above, bool)
            or not isinstance(if_above, (int, float))
            or not (0.0 <= if_above <= 1.0)
        ):
            raise ValueError(f"release_compiled: if_above must be a fraction in [0, 1], "
                             f"got {if_above!r}")  # fmt: skip
        maps = memory_mappings()
        if maps is None or maps[0] <= if_above * maps[1]:
            return False
    jax.clear_caches()
    gc.collect()
    return True
