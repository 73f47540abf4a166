"""A joint tree grown on the device: the flat arrays split in place, and the samples' leaves
and compatible sets refined after each round of splits instead of walked again.

:func:`split_leaves` is :meth:`rljc_jax.tree.JointTree.split` for many leaves at once, on
traced arrays; :func:`refine_leaves` and :func:`refine_compatible` equal
:func:`rljc_jax.walks.assign_leaves` and :func:`rljc_jax.walks.compatible_leaves` on the grown
tree, at the cost of one test per sample (or per compatible slot) of the split nodes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .tree import ACTION, NO_LEAF, NO_NODE, TreeArrays
from .walks import is_percept_test, node_test

__all__ = ["refine_leaves", "refine_compatible", "split_leaves", "COMPACT_WIDTH"]


def _refine_leaf(tree: TreeArrays, split_node, new_leaf, leaf, bits_row, real_row, action_row):
    """Leaf of one sample after the splits of one iteration, from its leaf before them.

    ``split_node[l]`` is the node that replaced leaf ``l`` (or -1), ``new_leaf[l]`` the leaf id
    of its false child (the true child keeps ``l``).
    """
    node = split_node[leaf]
    go_true = node_test(tree, jnp.maximum(node, 0), bits_row, real_row, action_row)
    return jnp.where((node >= 0) & ~go_true, new_leaf[leaf], leaf)


@jax.jit
def refine_leaves(tree: TreeArrays, split_node, new_leaf, leaf, bits, real, action):
    """Incremental leaf assignment: equals :func:`assign_leaves` on the grown tree.

    ``bits`` must already be canonical (:func:`canonical_bits`): this runs every iteration.
    """
    return jax.vmap(_refine_leaf, in_axes=(None, None, None, 0, 0, 0, 0))(
        tree, split_node, new_leaf, leaf, bits, real, action
    )


COMPACT_WIDTH = 32  # refined rows up to this wide (one uint32 mask) are packed, wider sorted
# (100k rows of 32 slots: packing 9.2 ms, sorting 30 ms, the running-count packing 27 ms)


def _slot_mask(*keeps):
    """The ``bool[m]`` flags of consecutive slot groups as one ``uint32`` mask (slot ``j`` of
    group ``g`` is bit ``g * m + j``; at most 32 slots in all). One sum over the ``m`` slots of
    every group's bits: a sum over the groups' concatenation evaluates each slot's flags once
    per group that reads them (the refinement's test ran twice, 1.2-1.6x slower)."""
    m = keeps[0].shape[0]
    j = jnp.arange(m, dtype=jnp.uint32)
    bits = [jnp.where(k, jnp.uint32(1) << (j + g * m), jnp.uint32(0)) for g, k in enumerate(keeps)]
    return jnp.sum(sum(bits), dtype=jnp.uint32)  # distinct bits: + is |


def _pack_row(vals, mask, fill):
    """The slots of ``vals`` whose bit is set in ``mask`` (``uint32``, :func:`_slot_mask`)
    moved to the front in order, then ``fill``: ``int32[W]`` for ``W <= 32``.

    Output slot ``p`` takes the slot of the mask's ``(p + 1)``-th set bit, found by a binary
    search on the population counts of its low bits (``floor(log2 W) + 1`` steps, all
    elementwise) and then a one-hot pick: no sort, scan or gather (a gather of the picked
    slots ran 1.2x slower)."""
    width = vals.shape[0]
    slots = jnp.arange(width, dtype=jnp.int32)
    at = jnp.zeros((width,), jnp.int32)  # the largest L with popcount(mask below L) <= p
    step = 1 << (width.bit_length() - 1)  # powers of two down from it sum to any L <= width
    while step:
        top = at + step
        below = jnp.where(
            top >= 32, jnp.uint32(0xFFFFFFFF),
            (jnp.uint32(1) << jnp.minimum(top, 31).astype(jnp.uint32)) - jnp.uint32(1),
        )  # fmt: skip
        fits = (top <= width) & (jax.lax.population_count(mask & below).astype(jnp.int32) <= slots)
        at = jnp.where(fits, top, at)
        step //= 2
    pick = jnp.sum(jnp.where(at[:, None] == slots[None, :], vals[None, :], 0), axis=1)
    return jnp.where(at < width, pick, fill), jax.lax.population_count(mask).astype(jnp.int32)


def _refine_row(tree, split_node, new_leaf, row, bits_row, real_row):
    """Compatible set of one percept after one iteration's splits (Eq. 14, incrementally):
    a leaf split on a percept test is replaced by the child the percept satisfies, a leaf
    split on an action test by both children. ``row`` is sentinel-padded; the new row
    ``int32[2M]`` is sorted (ascending ids, then the padding), with its count.

    The kept ids and the new ones (false children) go into one row of ``2M`` slots: up to
    ``COMPACT_WIDTH`` slots packed without a sort (:func:`_pack_row`), which needs the new ids
    to ascend with their leaves and to exceed the old ones, as :func:`split_leaves` and
    ``learner.grow`` number them; wider rows sorted (at 32 slots a sort had run 1.4x faster
    than two scatters that packed them in place: position-100k's refinement 40 -> 28 ms).
    """
    sentinel = tree.node_of_leaf.shape[0]
    valid = row < sentinel
    safe = jnp.where(valid, row, 0)
    node = jnp.where(valid, split_node[safe], -1)
    split = node >= 0
    percept = jax.vmap(lambda nd: is_percept_test(tree, nd))(jnp.maximum(node, 0))
    go_true = jax.vmap(lambda nd: node_test(tree, nd, bits_row, real_row, None))(
        jnp.maximum(node, 0)
    )
    moved = split & percept & ~go_true  # replaced by the false child
    kept = valid & ~moved
    added = moved | (split & ~percept)  # the new id of this entry: false child of its leaf
    width = 2 * row.shape[0]
    if width <= COMPACT_WIDTH:
        # the kept ids ascend, and the new ones too (false children are numbered in the order
        # of their leaves), all above the kept: the sorted row is the kept ids, then the new,
        # packed
        vals = jnp.concatenate([row, new_leaf[safe]])
        return _pack_row(vals, _slot_mask(kept, added), sentinel)
    both = jnp.concatenate(
        [jnp.where(kept, row, sentinel), jnp.where(added, new_leaf[safe], sentinel)]
    )
    return jnp.sort(both), jnp.sum(kept) + jnp.sum(added)


@jax.jit
def refine_compatible(tree: TreeArrays, split_node, new_leaf, rows, bits, real):
    """Incremental :func:`compatible_leaves`: rows ``int32[n, M]`` -> ``int32[n, 2M]`` and
    counts (callers trim the sentinel columns; each row sorted, its ids first, as
    :func:`compatible_leaves` gives them). ``bits`` must already be canonical."""
    return jax.vmap(_refine_row, in_axes=(None, None, None, 0, 0, 0))(
        tree, split_node, new_leaf, rows, bits, real
    )


# --------------------------------------------------------------------------- growth on the device
def split_leaves(tree: TreeArrays, n_nodes, n_leaves, split, kind, index, threshold):
    """Split every leaf ``l`` with ``split[l]`` by the test ``(kind[l], index[l],
    threshold[l])`` at once, on the device (pure, traceable, ``vmap``-able over trees).

    The result equals :meth:`JointTree.split` applied in ascending leaf order (what
    ``learner.grow`` does): the ``r``-th split leaf (counting from 0) gets the nodes
    ``n_nodes + 2r`` (true) and ``n_nodes + 2r + 1`` (false), and its false child the leaf id
    ``n_leaves + r``. The caller leaves room: ``n_leaves + sum(split) <= C // 2``.

    Args: ``split bool[Lc]``, ``kind, index int32[Lc]``, ``threshold float32[Lc]``;
    ``n_nodes, n_leaves`` int32 scalars. Returns ``(tree, n_nodes, n_leaves, split_node,
    new_leaf)``, the last two ``int32[Lc]`` as :func:`refine_leaves` takes them.
    """
    cap, lc = tree.kind.shape[0], tree.node_of_leaf.shape[0]
    split = split.astype(bool)
    rank = jnp.cumsum(split.astype(jnp.int32)) - 1
    node = tree.node_of_leaf
    t = n_nodes + 2 * rank
    new = n_leaves + rank
    at_node = jnp.where(split, node, cap)  # out of range: dropped
    at_t, at_f = jnp.where(split, t, cap), jnp.where(split, t + 1, cap)
    at_new = jnp.where(split, new, lc)
    leaves = jnp.arange(lc, dtype=jnp.int32)
    thr = threshold.astype(jnp.float32)
    a = tree.action_low.shape[1]
    is_action = split & (kind == ACTION)
    hit = is_action[:, None] & (jnp.arange(a)[None, :] == index[:, None])  # [Lc, a]
    low, high = tree.action_low, tree.action_high
    grown = TreeArrays(
        kind=tree.kind.at[at_node].set(kind, mode="drop"),
        index=tree.index.at[at_node].set(index, mode="drop"),
        threshold=tree.threshold.at[at_node].set(thr, mode="drop"),
        true_child=tree.true_child.at[at_node].set(t, mode="drop"),
        false_child=tree.false_child.at[at_node].set(t + 1, mode="drop"),
        leaf_id=tree.leaf_id.at[at_node]
        .set(NO_LEAF, mode="drop")
        .at[at_t]
        .set(leaves, mode="drop")
        .at[at_f]
        .set(new, mode="drop"),
        node_of_leaf=node.at[jnp.where(split, leaves, lc)]
        .set(t, mode="drop")
        .at[at_new]
        .set(t + 1, mode="drop"),
        action_low=low.at[at_new].set(
            jnp.where(hit, jnp.maximum(low, thr[:, None]), low), mode="drop"
        ),  # fmt: skip
        action_high=jnp.where(hit, jnp.minimum(high, thr[:, None]), high)
        .at[at_new]
        .set(high, mode="drop"),
    )
    count = jnp.sum(split.astype(jnp.int32))
    split_node = jnp.where(split, node, NO_NODE)
    new_leaf = jnp.where(split, new, 0)
    return grown, n_nodes + 2 * count, n_leaves + count, split_node, new_leaf
