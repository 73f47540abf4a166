"""The walks over a joint tree: leaf assignment, decision paths and compatible leaves.

Every walk calls the one shared :func:`node_test` (Eq. 12), so they cannot drift apart. A
walk of one sample is a ``lax.while_loop`` (the compatible-leaf walks carry an explicit DFS
stack); the public kernels ``vmap`` it over the samples. ``bits`` may be id rows (made
canonical here) or word bitmaps (:mod:`rljc_jax.words`).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from .tree import ACTION, BIT, LEAF, NO_NODE, REAL, TreeArrays
from .words import word_rows

__all__ = [
    "node_test",
    "is_percept_test",
    "leaf_of",
    "assign_leaves",
    "decision_path",
    "compatible_leaves",
    "best_compatible",
]


def node_test(tree: TreeArrays, node, bits_row, real_row, action_row):
    """Eq. (12): does the sample satisfy the test at ``node``? (``False`` at leaves).

    ``bits_row: int32[k]`` or None, ``real_row: float32[d]`` or None, ``action_row: float32[a]``
    or None (a missing part makes tests of that kind false).
    """
    kind = tree.kind[node]
    idx = tree.index[node]
    thr = tree.threshold[node]
    if bits_row is not None and bits_row.shape[0] and bits_row.dtype == jnp.uint32:
        # a word_bitmap row: one load and a shift
        w = jnp.clip(idx, 0, 32 * bits_row.shape[0] - 1)
        word = jnp.right_shift(bits_row[w >> 5], (w & 31).astype(jnp.uint32))
        bit = ((word & jnp.uint32(1)) == 1) & (idx >= 0) & (idx < 32 * bits_row.shape[0])
    elif bits_row is not None and bits_row.shape[0]:
        # canonical rows (see canonical_bits): binary search, O(log k) instead of O(k)
        k = bits_row.shape[0]
        pos = jnp.searchsorted(bits_row, idx, method="scan_unrolled")
        bit = (bits_row[jnp.minimum(pos, k - 1)] == idx) & (idx >= 0)
    else:
        bit = False
    if real_row is not None and real_row.shape[0]:
        real = real_row[jnp.clip(idx, 0, real_row.shape[0] - 1)] < thr
    else:
        real = False
    if action_row is not None and action_row.shape[0]:
        act = action_row[jnp.clip(idx, 0, action_row.shape[0] - 1)] < thr
    else:
        act = False
    return jnp.where(kind == BIT, bit, jnp.where(kind == REAL, real, (kind == ACTION) & act))


def is_percept_test(tree: TreeArrays, node):
    kind = tree.kind[node]
    return (kind == BIT) | (kind == REAL)


# --------------------------------------------------------------------------- leaf assignment
def leaf_of(tree: TreeArrays, bits_row, real_row, action_row):
    """Descent J(s, a) for one sample: the leaf id it reaches."""

    def body(node):
        go_true = node_test(tree, node, bits_row, real_row, action_row)
        return jnp.where(go_true, tree.true_child[node], tree.false_child[node])

    node = jax.lax.while_loop(lambda node: tree.kind[node] != LEAF, body, jnp.int32(0))
    return tree.leaf_id[node]


@jax.jit
def assign_leaves(tree: TreeArrays, bits, real, action):
    """Leaf id ``int32[n]`` of every (percept, action) pair; vmapped descent."""
    return jax.vmap(leaf_of, in_axes=(None, 0, 0, 0))(tree, word_rows(bits), real, action)


def _path_of(tree: TreeArrays, bits_row, real_row, action_row, max_depth: int):
    """Decision path: the nodes visited from the root to the leaf, ``-1`` padded."""

    def body(carry):
        node, path, i = carry
        path = path.at[i].set(node)
        go_true = node_test(tree, node, bits_row, real_row, action_row)
        nxt = jnp.where(go_true, tree.true_child[node], tree.false_child[node])
        return nxt, path, i + 1

    def cond(carry):
        node, _, i = carry
        return (tree.kind[node] != LEAF) & (i < max_depth)

    path0 = jnp.full((max_depth + 1,), NO_NODE, jnp.int32)
    node, path, i = jax.lax.while_loop(cond, body, (jnp.int32(0), path0, jnp.int32(0)))
    return path.at[i].set(node)


@partial(jax.jit, static_argnames=("max_depth",))
def decision_path(tree: TreeArrays, bits, real, action, max_depth: int):
    """Nodes on each sample's root-to-leaf path, ``int32[n, max_depth + 1]``, -1 padded."""
    return jax.vmap(_path_of, in_axes=(None, 0, 0, 0, None))(
        tree, word_rows(bits), real, action, max_depth
    )


# --------------------------------------------------------------------------- compatible leaves
def _fold_compatible(tree: TreeArrays, bits_row, real_row, stack_cap: int, init, visit_leaf):
    """Depth-first walk over C_J(s) (Eq. 14): percept tests pick one child, action tests both.

    ``visit_leaf(carry, leaf_id) -> carry`` is applied to every compatible leaf, in DFS order
    (true child first). The explicit stack replaces recursion; it holds at most ``depth + 1``
    and at most ``|C_J(s)|`` entries (:func:`walk_stack`). Returns ``(carry, lost)``: ``lost``
    says that the stack overflowed (``stack_cap`` below both bounds), so some leaves were not
    visited.
    """
    stack0 = jnp.zeros((stack_cap,), jnp.int32)  # root at slot 0

    def body(state):
        stack, sp, carry, lost = state
        node = stack[sp - 1]
        sp = sp - 1
        is_leaf = tree.kind[node] == LEAF
        percept = is_percept_test(tree, node)
        go_true = node_test(tree, node, bits_row, real_row, None)
        tc, fc = tree.true_child[node], tree.false_child[node]
        # percept test: push the chosen child; action test: push false, then true (popped first)
        first = jnp.where(percept, jnp.where(go_true, tc, fc), fc)
        n_push = jnp.where(is_leaf, 0, jnp.where(percept, 1, 2))
        stack = stack.at[sp].set(jnp.where(n_push > 0, first, stack[sp]), mode="drop")
        stack = stack.at[sp + 1].set(jnp.where(n_push > 1, tc, stack[sp + 1]), mode="drop")
        carry = jax.lax.cond(
            is_leaf, lambda c: visit_leaf(c, tree.leaf_id[node]), lambda c: c, carry
        )
        lost = lost | (sp + n_push > stack_cap)
        return stack, jnp.minimum(sp + n_push, stack_cap), carry, lost

    state = (stack0, jnp.int32(1), init, jnp.bool_(False))
    _, _, carry, lost = jax.lax.while_loop(lambda s: s[1] > 0, body, state)
    return carry, lost


def _compatible_list(tree, bits_row, real_row, stack_cap: int, max_compat: int):
    """Compatible leaf ids of one percept, ``int32[max_compat]`` padded with the leaf capacity
    (a sentinel larger than every id), plus their count (may exceed ``max_compat``: exact
    unless the walk's stack, of at most ``max_compat`` entries, overflowed, when it reads
    ``max_compat + 1``)."""
    sentinel = tree.node_of_leaf.shape[0]
    out0 = jnp.full((max_compat,), sentinel, jnp.int32)

    def visit(carry, leaf):
        out, count = carry
        return out.at[count].set(leaf, mode="drop"), count + 1

    (out, count), lost = _fold_compatible(
        tree, bits_row, real_row, stack_cap, (out0, jnp.int32(0)), visit
    )
    return jnp.sort(out), jnp.where(lost, jnp.maximum(count, max_compat + 1), count)


@partial(jax.jit, static_argnames=("stack_cap", "max_compat"))
def compatible_leaves(tree: TreeArrays, bits, real, stack_cap: int, max_compat: int):
    """C_J(s) for every percept (Eq. 14): sorted ids ``int32[n, max_compat]`` padded with the
    leaf capacity, and counts ``int32[n]`` (a count above ``max_compat`` means overflow).
    ``bits``: id rows or a :func:`word_bitmap`. ``stack_cap`` (from the tree's depth) is cut
    to ``max_compat`` (:func:`walk_stack`)."""
    cap = min(stack_cap, max(2, max_compat))
    return jax.vmap(_compatible_list, in_axes=(None, 0, 0, None, None))(
        tree, word_rows(bits), real, cap, max_compat
    )


def _best_compatible(tree, values, bits_row, real_row, stack_cap: int):
    """Eq. (15) for one percept: (max value, argmax leaf) over C_J(s), ties to the lowest id."""

    def visit(carry, leaf):
        best_v, best_l = carry
        v = values[leaf]
        better = (v > best_v) | ((v == best_v) & (leaf < best_l))
        return jnp.where(better, v, best_v), jnp.where(better, leaf, best_l)

    init = (jnp.float32(-jnp.inf), jnp.int32(tree.node_of_leaf.shape[0]))
    return _fold_compatible(tree, bits_row, real_row, stack_cap, init, visit)[0]


@partial(jax.jit, static_argnames=("stack_cap",))
def best_compatible(tree: TreeArrays, values, bits, real, stack_cap: int):
    """``(value float32[n], leaf int32[n])``: the best compatible leaf of each percept.
    ``bits``: id rows or a :func:`word_bitmap`; ``stack_cap`` must hold the tree's compatible
    sets (:func:`walk_stack` of its depth, or of its width bound)."""
    return jax.vmap(_best_compatible, in_axes=(None, None, 0, 0, None))(
        tree, values, word_rows(bits), real, stack_cap
    )
