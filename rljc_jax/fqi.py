"""Fitted Q Iteration with the joint tree as function approximator (paper Eqs. 13, 15-17).

The ``learn`` oracle of section 3.3 averages targets over the joint classes, so one FQI sweep is

    V[g]    = max_{l in C_J(g)} r[l]                                   (Eq. 15)
    r'[l]   = mean_{t : J(s_t, a_t) = l} (r_{t+1} + gamma (1 - done_t) V[g(s_{t+1})])  (Eq. 16)

where ``g`` indexes the *groups* of next percepts with identical compatible sets (computed once
per tree). Terminal transitions are not bootstrapped. A sweep costs ``O(G * M + nnz)`` where
``nnz`` is the number of distinct (leaf, next group) pairs: the per-sample database is folded
once per tree into per-leaf mean rewards and a sparse leaf-to-group weight list
(``docs/design.md`` §4).

Empty leaves (no interaction reaches them; never produced by :func:`rljc_jax.fit`, possible in
hand-made trees) keep their starting value.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ._scan import count_cumsum
from .fixed_point import iterate

__all__ = [
    "FQIProblem",
    "build_problem",
    "n_pairs",
    "trim_problem",
    "fqi",
    "bootstrap_values",
    "residuals",
    "group_by_compatible_set",
    "group_fast",
    "group_exact",
    "hash_weights",
]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FQIProblem:
    """Per-tree aggregates of the interaction database (padded, static shapes).

    - ``mean_reward: float32[Lc]`` mean of ``r_{t+1}`` over each leaf (0 for empty leaves)
    - ``count: float32[Lc]`` interactions per leaf
    - ``pair_leaf, pair_group: int32[P]``, ``pair_weight: float32[P]``: for each distinct
      (leaf, next group) pair of non-terminal transitions, the fraction of the leaf's
      interactions that go there; padding pairs have weight 0
    - ``group_leaves: int32[G, M]`` compatible leaves of each next-percept group, padded with
      ``Lc`` (a sentinel whose value is -inf)
    """

    mean_reward: jax.Array
    count: jax.Array
    pair_leaf: jax.Array
    pair_group: jax.Array
    pair_weight: jax.Array
    group_leaves: jax.Array


@partial(jax.jit, static_argnames=("n_leaves_cap", "n_groups_cap"))
def build_problem(
    leaf, next_group, group_leaves, reward, done, n_leaves_cap: int, n_groups_cap: int
) -> FQIProblem:
    """Fold the database ``(leaf[n], next_group[n], reward[n], done[n])`` into an FQIProblem.

    ``group_leaves`` is sliced to ``n_groups_cap`` rows; pairs are padded to ``n`` entries
    (:func:`n_pairs` counts the live ones; :func:`trim_problem` cuts the padding).
    """
    n = leaf.shape[0]
    # one scatter of two columns (each adds its updates in the same order as alone)
    sums = jax.ops.segment_sum(jnp.stack([jnp.ones_like(reward), reward], 1), leaf, n_leaves_cap)
    count = sums[:, 0]
    mean_reward = sums[:, 1] / jnp.maximum(count, 1.0)
    # distinct (leaf, group) pairs among non-terminal transitions: sort, then mark run starts
    g = jnp.where(done, n_groups_cap, next_group)  # terminal ones sort last, weight 0
    stride = n_groups_cap + 1
    if n_leaves_cap * stride < 2**32:  # one packed uint32 key: XLA sorts one operand fastest
        key = jnp.sort(leaf.astype(jnp.uint32) * jnp.uint32(stride) + g.astype(jnp.uint32))
        high = key // jnp.uint32(stride)  # one division (XLA:CPU: a kernel of its own)
        l_s = high.astype(jnp.int32)
        g_s = (key - high * jnp.uint32(stride)).astype(jnp.int32)
    else:
        order = jnp.lexsort((g, leaf))
        l_s, g_s = leaf[order], g[order]
    start = jnp.concatenate([jnp.ones((1,), bool), (l_s[1:] != l_s[:-1]) | (g_s[1:] != g_s[:-1])])
    pair_id = count_cumsum(start.astype(jnp.int32)) - 1  # int[n], dense ids of pairs
    live = (g_s < n_groups_cap).astype(jnp.float32)
    w = jax.ops.segment_sum(live / jnp.maximum(count[l_s], 1.0), pair_id, n)
    pair_leaf = jnp.zeros((n,), jnp.int32).at[pair_id].set(l_s)
    pair_group = jnp.zeros((n,), jnp.int32).at[pair_id].set(jnp.minimum(g_s, n_groups_cap - 1))
    return FQIProblem(mean_reward, count, pair_leaf, pair_group, w, group_leaves[:n_groups_cap])


def n_pairs(problem: FQIProblem):
    """The number of live (leaf, group) pairs: the others have weight 0 and come last."""
    return jnp.sum(problem.pair_weight > 0)


def trim_problem(problem: FQIProblem, n_groups_cap: int, n_pairs_cap: int) -> FQIProblem:
    """The same problem on fewer groups and pairs (caps at least the live counts)."""
    return FQIProblem(
        problem.mean_reward,
        problem.count,
        problem.pair_leaf[:n_pairs_cap],
        jnp.minimum(problem.pair_group[:n_pairs_cap], n_groups_cap - 1),
        problem.pair_weight[:n_pairs_cap],
        problem.group_leaves[:n_groups_cap],
    )


def bootstrap_values(r, group_leaves):
    """Eq. (15) for every group: ``max_{l in C_J(g)} r[l]`` (sentinel ids give -inf)."""
    r_ext = jnp.concatenate([r, jnp.full((1,), -jnp.inf, r.dtype)])
    return jnp.max(r_ext[group_leaves], axis=1)


def _sweep(problem: FQIProblem, r, gamma):
    """One application of Eq. (16) with the per-leaf-mean ``learn`` oracle."""
    v = bootstrap_values(r, problem.group_leaves)
    boot = jax.ops.segment_sum(
        problem.pair_weight * v[problem.pair_group], problem.pair_leaf, r.shape[0]
    )
    new = problem.mean_reward + gamma * boot
    return jnp.where(problem.count > 0, new, r)


@jax.jit
def fqi(problem: FQIProblem, r0, gamma, tol, max_iter):
    """Iterate Eq. (16) from ``r0: float32[Lc]`` until ``max |r_{i+1} - r_i| < tol``.

    Returns ``(r, n_sweeps, last_max_change)``. The sweep is a gamma-contraction in the max
    norm, so it converges from any start; warm starts only save sweeps.
    """

    return iterate(lambda r: _sweep(problem, r, gamma), r0.astype(jnp.float32), tol, max_iter)


@jax.jit
def residuals(r, leaf, next_group, group_leaves, reward, done, gamma):
    """Bellman residuals of Eq. (17), ``float32[n]``:
    ``r[J(s_t, a_t)] - r_{t+1} - gamma * (1 - done_t) * max_{l in C_J(s_{t+1})} r[l]``."""
    v = bootstrap_values(r, group_leaves)
    return r[leaf] - reward - gamma * jnp.where(done, 0.0, v[next_group])


def _hashes(rows, key):
    """Two 32-bit hashes of each row (uint32 sums wrap the same whatever their order); ``key``
    is a PRNG key (its weights drawn here) or the weights ``uint32[2, m]`` themselves."""
    m = rows.shape[1]
    if key.ndim == 2:
        w = key
    else:
        w = jax.random.bits(key, (2, m), jnp.uint32) | jnp.uint32(1)
    u = rows.astype(jnp.uint32)
    h1 = jnp.sum(u * w[0][None, :], axis=1, dtype=jnp.uint32)
    h2 = jnp.sum((u + jnp.uint32(0x9E3779B9)) * w[1][None, :], axis=1, dtype=jnp.uint32)
    return h1, h2


def hash_weights(key_data, m: int) -> np.ndarray:
    """The rows' hash weights ``uint32[2, m]`` of the threefry key with data ``key_data``
    (``uint32[2]``), made on the host: ``jax.random.bits(key, (2, m)) | 1`` bit for bit (with
    ``jax_threefry_partitionable``, JAX's default; otherwise other odd weights, as good). In a
    jitted fold, JAX's threefry compiles about 20 kernels (a loop of five steps of rounds)."""
    u = np.uint32
    rotate = lambda v, d: (v << u(d)) | (v >> u(32 - d))  # noqa: E731
    k1, k2 = (u(k) for k in np.asarray(key_data, np.uint32))
    ks = (k1, k2, k1 ^ k2 ^ u(0x1BD11BDA))
    with np.errstate(over="ignore"):
        x0 = np.zeros((2, m), np.uint32) + ks[0]  # the counts' high words (0), then the low
        x1 = np.arange(2 * m, dtype=np.uint32).reshape(2, m) + ks[1]
        for i in range(5):  # threefry2x32's 20 rounds (jax's _threefry2x32_lowering)
            for r in ((13, 15, 26, 6), (17, 29, 16, 24))[i % 2]:
                x0 = x0 + x1
                x1 = rotate(x1, r) ^ x0
            x0 = x0 + ks[(i + 1) % 3]
            x1 = x1 + ks[(i + 2) % 3] + u(i + 1)
    return (x0 ^ x1) | u(1)


def _group_exact(rows, h1, h2):
    """Groups by sorting rows on (h1, h2) and comparing neighbours: exact whatever the hashes."""
    n = rows.shape[0]
    order = jnp.lexsort((h2, h1))
    sorted_rows = rows[order]
    new = jnp.concatenate(
        [jnp.ones((1,), bool), jnp.any(sorted_rows[1:] != sorted_rows[:-1], axis=1)]
    )
    gid_sorted = count_cumsum(new.astype(jnp.int32)) - 1
    group = jnp.zeros((n,), jnp.int32).at[order].set(gid_sorted)
    table = jnp.zeros_like(rows).at[gid_sorted].set(sorted_rows)
    return group, table, gid_sorted[-1] + 1


def _group_hashed(rows, h1):
    """Groups by the hash ``h1`` alone, and whether two different rows share one."""
    sorted_h = jnp.sort(h1)
    new = jnp.concatenate([jnp.ones((1,), bool), sorted_h[1:] != sorted_h[:-1]])
    dense = count_cumsum(new.astype(jnp.int32)) - 1  # group of each sorted position
    group = dense[jnp.searchsorted(sorted_h, h1)]
    table = jnp.zeros_like(rows).at[group].set(rows)  # one member's row per group
    collision = jnp.any(table[group] != rows)
    return group, table, dense[-1] + 1, collision


def group_fast(rows, key):
    """:func:`group_by_compatible_set`'s fast path alone (traceable): ``(group, table,
    n_groups, collision)``; where ``collision`` is true the grouping is wrong and
    :func:`group_exact` must replace it. A caller that reads ``collision`` anyway compiles
    the exact path only when it happens. ``key``: a PRNG key, or the hash weights
    ``uint32[2, M]`` themselves (:func:`hash_weights`, as the fit passes them)."""
    return _group_hashed(rows, _hashes(rows, key)[0])


def group_exact(rows, key):
    """:func:`group_by_compatible_set`'s exact path alone (traceable); ``key`` as for
    :func:`group_fast`."""
    return _group_exact(rows, *_hashes(rows, key))


@jax.jit
def group_by_compatible_set(rows, key=None):
    """Group percepts whose compatible-leaf lists (sorted rows ``int32[n, M]``) are identical.

    Returns ``(group int32[n], table int32[n, M], n_groups)``: ``table[g]`` is the list of group
    ``g`` (rows past ``n_groups`` are padding), groups numbered in the order of a 32-bit hash
    ``h1`` of their rows (weights drawn from ``key``, default ``key(0)``). The fast path sorts
    the hashes alone (XLA sorts one operand fastest) and checks every row against its group's;
    if two different rows share a hash, the exact path groups by sorting on ``(h1, h2)`` and
    comparing neighbours, so the grouping is exact whatever the hashes do (a collision there
    can only split a group in two, never merge two). Both paths number groups alike.
    """
    key = jax.random.key(0) if key is None else key
    h1, h2 = _hashes(rows, key)
    group, table, n_groups, collision = _group_hashed(rows, h1)
    return jax.lax.cond(
        collision,
        lambda: _group_exact(rows, h1, h2),
        lambda: (group, table, n_groups),
    )
