"""``cpu_jit`` / ``quick_jit``: ``jax.jit`` with XLA:CPU compiler options that make a fit's
kernels compile faster, and give the same results bit for bit (docs/design.md §5).

XLA:CPU pays about 10-20 ms of compile time per kernel, whatever its size, so the options cut
kernels or their cost:

- ``SEARCH_COMPILE`` (every kernel of the fit): no ``tree_reduction_rewriter``. That pass
  splits every reduction of more than 32 elements into a reduce-window and a smaller
  reduction (2-3 kernels in place of 1), for the accuracy of long float sums. The fit's
  programs reduce floats only by max (their sums are scatters, or integer counts), where
  the order changes nothing; the split search compiled in 11 % less time and ran as fast.
- ``QUICK_COMPILE`` (the fold, the solve, the incremental assignment) adds
  ``xla_cpu_use_fusion_emitters = false``, the older elemental emitters: 15-45 % less compile
  time, as fast for these gather-and-elementwise kernels (the split search keeps the default:
  its scatters and reductions ran 1.5-2x slower without them).

Measured and not kept: cumulative sums in blocks of 128 rather than 16
(``xla_reduce_window_rewrite_base_length``: 2 levels of kernels in place of 4 at 10k
elements, 0.15 s less compile for the fold) made the fold and the refinement 15-20 % slower at
100k interactions (each block's sums are a window of 128 adds per element).

The options are passed only when the default backend is the CPU: other backends compile as
``jax.jit`` does.
"""

from __future__ import annotations

import functools

import jax

SEARCH_COMPILE = {"xla_disable_hlo_passes": "tree_reduction_rewriter"}
QUICK_COMPILE = {**SEARCH_COMPILE, "xla_cpu_use_fusion_emitters": False}


def cpu_jit(fun=None, *, options: dict, **jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)``, compiled with ``options`` on the CPU (usable as a
    decorator, with or without arguments). ``_cache_size()`` counts both variants; ``lower``
    lowers the one this backend calls."""
    if fun is None:
        return functools.partial(cpu_jit, options=options, **jit_kwargs)
    plain = jax.jit(fun, **jit_kwargs)
    tuned = jax.jit(fun, compiler_options=options, **jit_kwargs)

    def pick():
        return tuned if jax.default_backend() == "cpu" else plain

    @functools.wraps(fun)
    def call(*args, **kwargs):
        return pick()(*args, **kwargs)

    # the jitted functions' own attributes, on the wrapper (the tests' compilation guard)
    call._cache_size = lambda: plain._cache_size() + tuned._cache_size()  # type: ignore[attr-defined]
    call.lower = lambda *args, **kwargs: pick().lower(*args, **kwargs)  # type: ignore[attr-defined]
    return call


def quick_jit(fun=None, **jit_kwargs):
    """:func:`cpu_jit` with ``QUICK_COMPILE``."""
    return cpu_jit(fun, options=QUICK_COMPILE, **jit_kwargs)


def search_jit(fun=None, **jit_kwargs):
    """:func:`cpu_jit` with ``SEARCH_COMPILE``."""
    return cpu_jit(fun, options=SEARCH_COMPILE, **jit_kwargs)
