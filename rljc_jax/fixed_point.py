"""The one fixed-point loop: apply a contraction until its largest change falls under ``tol``.

FQI on the joint tree (Eq. 16), RLVC's Q table (Eq. 4) and the maze's two ground-truth solvers
are all value iterations; they share this ``lax.while_loop``. Depends on nothing in ``rljc_jax``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["iterate"]


def iterate(sweep, x0, tol, max_iter):
    """Apply ``sweep`` to ``x0`` until ``max |x_{i+1} - x_i| < tol`` or ``max_iter`` sweeps.

    Returns ``(x, sweeps int32[], last max change float32[])`` (traceable; jit at the caller).
    """

    def cond(state):
        _, i, delta = state
        return (i < max_iter) & (delta >= tol)

    def body(state):
        x, i, _ = state
        new = sweep(x)
        return new, i + 1, jnp.max(jnp.abs(new - x))

    return jax.lax.while_loop(cond, body, (x0, jnp.int32(0), jnp.float32(jnp.inf)))
