"""``quick_jit``: ``jax.jit`` for kernels that compile faster with XLA:CPU's elemental emitters.

XLA:CPU compiles each fusion through its MLIR fusion emitters by default. For the fit's
gather-and-elementwise kernels (the fold, the solve, the incremental assignment) the older
elemental emitters (``xla_cpu_use_fusion_emitters = false``) give the same results, bit for
bit, and run as fast, but compile in about 15-45 % less time (docs/design.md §5). The split
search keeps the default: its scatters and reductions ran 1.5-2x slower without them.

The option is passed only when the default backend is the CPU: other backends compile as
``jax.jit`` does.
"""

from __future__ import annotations

import functools

import jax

QUICK_COMPILE = {"xla_cpu_use_fusion_emitters": False}


def quick_jit(fun=None, **jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)``, compiled with ``QUICK_COMPILE`` on the CPU (usable as a
    decorator, with or without arguments). ``_cache_size()`` counts both variants."""
    if fun is None:
        return functools.partial(quick_jit, **jit_kwargs)
    plain = jax.jit(fun, **jit_kwargs)
    quick = jax.jit(fun, compiler_options=QUICK_COMPILE, **jit_kwargs)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        return (quick if jax.default_backend() == "cpu" else plain)(*args, **kwargs)

    call._cache_size = lambda: plain._cache_size() + quick._cache_size()
    return call
