"""Compiling ahead: kernels the fit will need, compiled in a background thread meanwhile.

XLA compiles a jitted function once per shape signature and static arguments, at its first
call, and the caller waits. A fit knows some of its later signatures early: the kernels of
the first iteration's split search and refinement (their shapes are the data's and the tree's
capacity) and the next size bucket of a kernel whose static size grows with the tree (FQI's
group bucket, the split search's chunk of aliased classes). :func:`compile_ahead` lowers and
compiles such a call in one background thread while the main thread goes on; JAX's
compilation caches are shared between threads, so the later call finds the executable ready.
A :func:`kernel` (a jitted function so wrapped) called while its own signature is still
compiling in the background waits for it instead of compiling it a second time.

The same program is compiled, only earlier, so results never depend on it. A signature that
does not match the real call later costs a compilation and changes nothing else; an error in
the background is dropped (the real call compiles, and raises, as it would have).
``RLJC_COMPILE_AHEAD=0`` turns it off (each kernel then compiles at its first call).
"""

from __future__ import annotations

import functools
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import jax
import numpy as np

__all__ = ["ENV", "Kernel", "abstract", "compile_ahead", "enabled", "kernel", "wait"]

ENV = "RLJC_COMPILE_AHEAD"

_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None
_seen: set = set()  # the signatures submitted (each once)
_inflight: dict = {}  # fn -> {signature: Future}, while compiling


def enabled() -> bool:
    """Whether :func:`compile_ahead` compiles (``$RLJC_COMPILE_AHEAD`` is not ``0``)."""
    return os.environ.get(ENV, "1") != "0"


def _leaf(x):
    if isinstance(x, jax.Array):  # a committed array's placement is part of the signature
        sharding = x.sharding if x.committed else None
        return jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=x.aval.weak_type,
                                    sharding=sharding)  # fmt: skip
    if isinstance(x, (np.ndarray, np.generic)):
        return jax.ShapeDtypeStruct(np.shape(x), x.dtype)
    return x  # a ShapeDtypeStruct already, or a Python scalar (traced as the real call does)


def abstract(tree):
    """``tree`` with every array replaced by its ``jax.ShapeDtypeStruct`` (shape, dtype, weak
    type, placement if committed): what lowering needs, without keeping the arrays alive."""
    return jax.tree.map(_leaf, tree)


def _signature(args, kwargs):
    leaves, treedef = jax.tree.flatten(abstract((args, kwargs)))
    return str(treedef), tuple(
        (leaf.shape, str(leaf.dtype), leaf.weak_type, str(leaf.sharding))
        if isinstance(leaf, jax.ShapeDtypeStruct)
        else (type(leaf).__name__, leaf)
        for leaf in leaves
    )


class Kernel:
    """A jitted function that, called while its own signature compiles ahead, waits for that
    compilation instead of starting a second one (:func:`kernel`)."""

    def __init__(self, jitted):
        self.jitted = jitted
        functools.update_wrapper(self, jitted)

    def __call__(self, *args, **kwargs):
        if self in _inflight:  # rare: only while a compilation of this kernel is in flight
            leaves = jax.tree.leaves((args, kwargs))
            if not any(isinstance(x, jax.core.Tracer) for x in leaves):  # a call, not a trace
                sig = _signature(args, kwargs)
                with _lock:
                    future = _inflight.get(self, {}).get(sig)
                if future is not None:
                    future.result()
        return self.jitted(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self.jitted.lower(*args, **kwargs)

    def __getattr__(self, name):  # the rest of the jitted function's interface
        if name == "jitted":  # not set yet (a copy in construction)
            raise AttributeError(name)
        return getattr(self.jitted, name)


def kernel(jitted) -> Kernel:
    """Wrap a jitted function as a :class:`Kernel` (a decorator, outside ``jax.jit``)."""
    return Kernel(jitted)


def _compile(fn, args, kwargs) -> None:
    try:
        fn.lower(*args, **kwargs).compile()
    except Exception:  # noqa: BLE001 - the real call compiles (and raises) as it would have
        pass


def _done(fn, sig):
    def callback(_future):
        with _lock:
            pending = _inflight.get(fn)
            if pending is not None:
                pending.pop(sig, None)
                if not pending:
                    del _inflight[fn]

    return callback


def compile_ahead(fn, *args, **kwargs) -> Future | None:
    """Compile the jitted ``fn(*args, **kwargs)`` in the background, once per signature.

    ``args`` and ``kwargs`` are those of the later call (static arguments included, by
    keyword as the call passes them); arrays may be given as arrays or as
    ``jax.ShapeDtypeStruct``. Returns the compilation's future, or None when that signature
    was already submitted or compiling ahead is off.
    """
    if not enabled():
        return None
    args, kwargs = abstract(args), abstract(kwargs)
    sig = _signature(args, kwargs)
    global _pool
    with _lock:
        if (fn, sig) in _seen:
            return None
        _seen.add((fn, sig))
        if _pool is None:
            _pool = ThreadPoolExecutor(1, thread_name_prefix="rljc-compile-ahead")
        future = _pool.submit(_compile, fn, args, kwargs)
        _inflight.setdefault(fn, {})[sig] = future
    future.add_done_callback(_done(fn, sig))
    return future


def _after_fork_in_child() -> None:  # the pool's thread does not exist in a forked child
    global _pool, _lock
    _pool, _lock = None, threading.Lock()
    _seen.clear()
    _inflight.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def wait(forget: bool = False) -> None:
    """Wait for every compilation in flight; ``forget``: submit each signature again later
    (after the in-memory caches were dropped, ``cache.release_compiled``)."""
    with _lock:
        pending = [f for sigs in _inflight.values() for f in sigs.values()]
    for f in pending:
        f.result()
    if forget:
        with _lock:
            _seen.clear()
