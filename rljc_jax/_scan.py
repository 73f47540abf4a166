"""``count_cumsum``: inclusive prefix sums of counts as two matrix products (docs/design.md §5).

XLA:CPU lowers ``jnp.cumsum`` of ``n`` elements to a reduce-window that it rewrites into levels
of 16 (a scan of each block of 16, the blocks' totals scanned again, and so on, then added
back): 6-8 kernels at 2k-10k elements, each 10-20 ms of compile time. The integer prefix sums of
a fit (the ranks of flagged items, the first positions of sorted blocks, dense ids of sorted
runs) are counts: their partial sums are integers below ``2**24``, which float32 holds exactly
whatever the order of the additions. So they can be matrix products with triangular matrices
of ones (XLA:CPU calls a library routine for a dot, with no kernel to compile):

    x[n] -> X[r, c] (zero-padded rows of c = 128)
    P = X @ [U | 1]     within-row inclusive sums and each row's total  (U[i, j] = i <= j)
    Q = L @ P           sums of the rows before each row                (L[i, j] = j < i)
    out = P[:, :c] + Q[:, c]

Two kernels and two library calls, the same integers as ``jnp.cumsum`` bit for bit. The form
serves ``n <= 128 * 128``; longer inputs (where the products grow as ``n * r``, and a fit's
compile time matters less than its run) keep ``jnp.cumsum``, as do totals of ``2**24`` or more.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

BLOCK = 128  # c, the row length
MAX_N = BLOCK * BLOCK  # the longest input the matrix form serves (r <= c)
MIN_N = 17  # shorter inputs: one reduce-window of at most 16, one kernel already
_EXACT = 2**24  # float32 holds every integer below it


def _triangles(r: int, c: int):
    i, j = np.arange(c)[:, None], np.arange(c)[None, :]
    upper = np.concatenate([(i <= j), np.ones((c, 1), bool)], axis=1).astype(np.float32)
    k, m = np.arange(r)[:, None], np.arange(r)[None, :]
    lower = (m < k).astype(np.float32)
    return upper, lower


def count_cumsum(x, total: int | None = None):
    """``jnp.cumsum(x)`` of nonnegative integers ``x: int[n]`` whose sum is below ``total``
    (static; default ``n``, as for 0/1 flags), as ``int32[n]``: equal bit for bit.

    The matrix form above for ``MIN_N <= n <= MAX_N`` and ``total < 2**24``; ``jnp.cumsum``
    otherwise."""
    n = x.shape[0]
    total = n if total is None else total
    if not (MIN_N <= n <= MAX_N) or total >= _EXACT:
        return jnp.cumsum(x).astype(jnp.int32)
    c = BLOCK if n > BLOCK else n
    r = -(-n // c)
    upper, lower = _triangles(r, c)
    rows = jnp.pad(x.astype(jnp.float32), (0, r * c - n)).reshape(r, c)
    within = jnp.dot(rows, upper, precision="highest")  # [r, c + 1]
    before = jnp.dot(lower, within, precision="highest")  # [r, c + 1]
    out = within[:, :c] + before[:, c:]
    return out.reshape(-1)[:n].astype(jnp.int32)
