"""The joint classifier J as flat arrays (paper sections 2.2, 3.2).

Layout (scikit-learn ``Tree`` style): one array per node field, node capacity ``C`` (a power of
two, doubled on growth), leaf capacity ``C // 2`` (a binary tree with ``L`` leaves has ``2L - 1``
nodes). Node 0 is the root; children always have larger ids than their parent.

Padding rules:

- ``kind[i] == LEAF`` at leaves *and* at unused slots ``i >= n_nodes``.
- ``true_child``/``false_child`` are ``NO_NODE`` (-1) at leaves and unused slots.
- ``leaf_id[i]`` is the dense leaf id ``0..L-1`` at leaves, ``NO_LEAF`` (-1) elsewhere.
- ``node_of_leaf[l]`` is ``NO_NODE`` for unused leaf slots ``l >= n_leaves``.
- ``action_low/high[l]`` is the box of actions that reach leaf ``l`` (its action tests applied to
  ``[action_low, action_high]``); unused slots hold the full box.

Tests (paper Eq. 12): ``BIT``: visual word ``index`` present in ``bits``; ``REAL``:
``real[index] < threshold``; ``ACTION``: ``action[index] < threshold``. A sample goes to
``true_child`` when the test holds. The walks over these arrays are in :mod:`rljc_jax.walks`
(every one calls the shared :func:`rljc_jax.walks.node_test`), their growth on the device in
:mod:`rljc_jax.tree_growth`, the visual words' forms in :mod:`rljc_jax.words`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .words import word_bitmap

LEAF, BIT, REAL, ACTION = 0, 1, 2, 3
KIND_NAMES = {LEAF: "leaf", BIT: "bit", REAL: "real", ACTION: "action"}
NO_NODE = -1
NO_LEAF = -1

__all__ = [
    "LEAF",
    "BIT",
    "REAL",
    "ACTION",
    "NO_NODE",
    "NO_LEAF",
    "JointTree",
    "TreeArrays",
    "walk_stack",
    "stack_capacity",
    "compatible_width",
    "tested_vocab",
    "model_words",
]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class TreeArrays:
    """Device view of a :class:`JointTree`: arrays only (capacity is their static shape)."""

    kind: jax.Array  # int32[C]
    index: jax.Array  # int32[C]
    threshold: jax.Array  # float32[C]
    true_child: jax.Array  # int32[C]
    false_child: jax.Array  # int32[C]
    leaf_id: jax.Array  # int32[C]
    node_of_leaf: jax.Array  # int32[C // 2]
    action_low: jax.Array  # float32[C // 2, a]
    action_high: jax.Array  # float32[C // 2, a]


@dataclass
class JointTree:
    """Host-side tree that grows between outer iterations (NumPy arrays, mutable counters)."""

    kind: np.ndarray
    index: np.ndarray
    threshold: np.ndarray
    true_child: np.ndarray
    false_child: np.ndarray
    leaf_id: np.ndarray
    node_of_leaf: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    full_low: np.ndarray  # float32[a], the whole action box
    full_high: np.ndarray
    n_nodes: int
    n_leaves: int

    ARRAY_FIELDS = (
        "kind",
        "index",
        "threshold",
        "true_child",
        "false_child",
        "leaf_id",
        "node_of_leaf",
        "action_low",
        "action_high",
    )

    # ----------------------------------------------------------------- construction
    @classmethod
    def root(cls, action_low, action_high, capacity: int = 64) -> JointTree:
        """J_0: a single leaf whose action box is ``[action_low, action_high]``."""
        low = np.asarray(action_low, np.float32).reshape(-1)
        high = np.asarray(action_high, np.float32).reshape(-1)
        capacity = max(4, 1 << (int(capacity) - 1).bit_length())
        tree = cls._empty(capacity, low, high)
        tree.leaf_id[0] = 0
        tree.node_of_leaf[0] = 0
        tree.n_nodes, tree.n_leaves = 1, 1
        return tree

    @classmethod
    def _empty(cls, capacity, low, high) -> JointTree:
        lc = capacity // 2
        return cls(
            kind=np.full(capacity, LEAF, np.int32),
            index=np.zeros(capacity, np.int32),
            threshold=np.zeros(capacity, np.float32),
            true_child=np.full(capacity, NO_NODE, np.int32),
            false_child=np.full(capacity, NO_NODE, np.int32),
            leaf_id=np.full(capacity, NO_LEAF, np.int32),
            node_of_leaf=np.full(lc, NO_NODE, np.int32),
            action_low=np.tile(low, (lc, 1)),
            action_high=np.tile(high, (lc, 1)),
            full_low=low.copy(),
            full_high=high.copy(),
            n_nodes=0,
            n_leaves=0,
        )

    @property
    def capacity(self) -> int:
        return int(self.kind.shape[0])

    @property
    def leaf_capacity(self) -> int:
        return self.capacity // 2

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[1])

    def copy(self) -> JointTree:
        arrays = {k: v.copy() for k, v in self.__dict__.items() if isinstance(v, np.ndarray)}
        return dataclasses.replace(self, **arrays)  # type: ignore[arg-type]

    def _grow_to(self, capacity: int) -> None:
        """Double the capacity until it holds ``capacity`` nodes (padding as documented)."""
        new_cap = self.capacity
        while new_cap < capacity:
            new_cap *= 2
        if new_cap == self.capacity:
            return
        bigger = JointTree._empty(new_cap, self.full_low, self.full_high)
        c, lc = self.capacity, self.leaf_capacity
        for name in ("kind", "index", "threshold", "true_child", "false_child", "leaf_id"):
            getattr(bigger, name)[:c] = getattr(self, name)
        for name in ("node_of_leaf", "action_low", "action_high"):
            getattr(bigger, name)[:lc] = getattr(self, name)
        for name in self.ARRAY_FIELDS:
            setattr(self, name, getattr(bigger, name))

    def split(self, leaf: int, kind: int, index: int, threshold: float) -> tuple[int, int]:
        """Replace leaf ``leaf`` by a test; returns the leaf ids of (true, false) children.

        The true child keeps the parent's leaf id (so per-leaf values warm-start in place); the
        false child gets the next free id. Capacity doubles when needed.
        """
        if kind not in (BIT, REAL, ACTION):
            raise ValueError(f"unknown test kind {kind}")
        node = int(self.node_of_leaf[leaf])
        if node < 0 or self.kind[node] != LEAF:
            raise ValueError(f"leaf {leaf} is not a leaf of this tree")
        if self.n_nodes + 2 > self.capacity or self.n_leaves + 1 > self.leaf_capacity:
            self._grow_to(2 * self.capacity)
        t, f = self.n_nodes, self.n_nodes + 1
        new_leaf = self.n_leaves
        self.kind[node], self.index[node] = kind, index
        self.threshold[node] = np.float32(threshold)
        self.true_child[node], self.false_child[node] = t, f
        self.leaf_id[node] = NO_LEAF
        self.leaf_id[t], self.leaf_id[f] = leaf, new_leaf
        self.node_of_leaf[leaf], self.node_of_leaf[new_leaf] = t, f
        low, high = self.action_low[leaf].copy(), self.action_high[leaf].copy()
        self.action_low[new_leaf], self.action_high[new_leaf] = low, high
        if kind == ACTION:  # true side: a_i < t ; false side: a_i >= t
            thr = np.float32(threshold)
            self.action_high[leaf, index] = min(high[index], thr)
            self.action_low[new_leaf, index] = max(low[index], thr)
        self.n_nodes += 2
        self.n_leaves += 1
        return leaf, new_leaf

    # ----------------------------------------------------------------- statistics
    def depth(self) -> int:
        """Maximum root-to-leaf depth (one forward pass: children ids exceed parents')."""
        d = np.zeros(self.capacity, np.int64)
        for i in range(self.n_nodes):
            if self.kind[i] != LEAF:
                d[self.true_child[i]] = d[self.false_child[i]] = d[i] + 1
        return int(d[: self.n_nodes].max()) if self.n_nodes else 0

    def n_tests(self, kinds: tuple[int, ...]) -> int:
        return int(np.isin(self.kind[: self.n_nodes], list(kinds)).sum())

    def as_arrays(self) -> TreeArrays:
        """The device view: one ``device_put`` of copies of the nine arrays (uncommitted, as
        NumPy inputs are; ``jnp.asarray`` would compile a staging program for every new shape).
        Copies, because the transfer may still be reading them (or share their memory) when
        the next :meth:`split` writes the tree's arrays."""
        arrays = tuple(getattr(self, k).copy() for k in self.ARRAY_FIELDS)
        return TreeArrays(*jax.device_put(arrays))

    def packed(self, *extra: np.ndarray) -> np.ndarray:
        """The nine arrays (and ``extra`` int32 arrays after them) in one new ``int32`` buffer,
        the floats by their bits: one transfer instead of nine (about 3x cheaper), unpacked
        inside a jitted kernel by :func:`unpack_tree`. A copy, as :meth:`as_arrays`'s are."""
        parts = [np.ascontiguousarray(getattr(self, k), np.int32).reshape(-1)
                 if k not in ("threshold", "action_low", "action_high")
                 else np.ascontiguousarray(getattr(self, k), np.float32).reshape(-1).view(np.int32)
                 for k in self.ARRAY_FIELDS]  # fmt: skip
        return np.concatenate(parts + [np.asarray(x, np.int32).reshape(-1) for x in extra])

    def describe(self) -> str:
        """Human-readable tree (for notebooks and debugging)."""
        lines = []

        def walk(node, depth):
            pad = "  " * depth
            k = int(self.kind[node])
            if k == LEAF:
                lines.append(f"{pad}leaf {self.leaf_id[node]}")
                return
            i, t = int(self.index[node]), float(self.threshold[node])
            test = {
                BIT: f"word {i} present",
                REAL: f"real[{i}] < {t:.4g}",
                ACTION: f"action[{i}] < {t:.4g}",
            }[k]
            lines.append(f"{pad}{test}?")
            walk(int(self.true_child[node]), depth + 1)
            walk(int(self.false_child[node]), depth + 1)

        walk(0, 0)
        return "\n".join(lines)


def stack_capacity(depth: int) -> int:
    """Static DFS stack size for a tree of ``depth`` (bucketed to limit recompilations)."""
    need = depth + 2
    return max(16, 1 << (need - 1).bit_length())


def compatible_width(kind: np.ndarray, true_child: np.ndarray, false_child: np.ndarray,
                     n_nodes: int) -> int:  # fmt: skip
    """An upper bound of the compatible-set size of any percept in one tree (host): a leaf
    counts 1, a percept test the larger child, an action test both children."""
    w = np.ones(max(n_nodes, 1), np.int64)
    for i in range(n_nodes - 1, -1, -1):  # children ids exceed their parent's
        k = kind[i]
        if k == LEAF:
            continue
        t, f = true_child[i], false_child[i]  # as the walk: percept tests take one child
        w[i] = max(w[t], w[f]) if k in (BIT, REAL) else w[t] + w[f]
    return int(w[0])


def unpack_tree(buf, capacity: int, action_dim: int, n_extra: int = 0):
    """:meth:`JointTree.packed`'s buffer back into ``TreeArrays`` (slices and bitcasts; call
    it inside a jitted kernel, where they cost nothing), and the ``n_extra`` arrays of
    ``capacity // 2`` ids packed after them: ``(tree, [extra...])``."""
    c, lc, a = capacity, capacity // 2, action_dim
    sizes = (c, c, c, c, c, c, lc, lc * a, lc * a) + (lc,) * n_extra
    ends = np.cumsum(sizes)
    part = [buf[e - n : e] for n, e in zip(sizes, ends, strict=True)]
    f32 = lambda x: jax.lax.bitcast_convert_type(x, jnp.float32)  # noqa: E731
    tree = TreeArrays(part[0], part[1], f32(part[2]), part[3], part[4], part[5], part[6],
                      f32(part[7]).reshape(lc, a), f32(part[8]).reshape(lc, a))  # fmt: skip
    return tree, part[9:]


def tested_vocab(kind: np.ndarray, index: np.ndarray) -> int:
    """1 + the largest word id that a tree's BIT tests ask for (0 without any; host): a
    :func:`word_bitmap` over fewer words would answer those tests wrongly."""
    kind, index = np.asarray(kind), np.asarray(index)
    words = index[kind == BIT]
    return int(words.max()) + 1 if words.size else 0


def model_words(bits, vocab_size: int, kind: np.ndarray, index: np.ndarray):
    """A model's query words as a :func:`word_bitmap` over its vocabulary, widened to every
    word its tree(s) test (``kind``/``index``, any leading shape; a hand-made tree may test
    past ``vocab_size``). Traceable in ``bits``. A bitmap already (``uint32``, e.g. the
    sensor's ``sense.words``) is returned as it is: a test of a word past its width reads
    absent, as the dropped ids of :func:`word_bitmap` do."""
    if bits.dtype == jnp.uint32:
        return bits
    return word_bitmap(bits, max(1, int(vocab_size), tested_vocab(kind, index)))


def walk_stack(depth: int, width: int | None = None) -> int:
    """The DFS stack of a compatible-set walk: :func:`stack_capacity` of ``depth``, or fewer
    slots when ``width`` bounds the compatible sets. Every entry of the stack is the root of
    a subtree that still holds at least one compatible leaf, so the stack never holds more
    entries than the set has leaves. The walk carries its stack in every step of its loop (under
    ``vmap``, for every percept), so a stack of the width instead of the depth makes it several
    times faster on deep trees (a 10-tree forest of depth 140 and width 11: about 4x). The cut
    is rounded up to a power of two (it is a static size: fewer compilations)."""
    cap = stack_capacity(depth)
    if width is None:
        return cap
    # a power of two, so that models of similar width share one compiled walk
    return max(2, min(cap, 1 << (max(int(width), 1) - 1).bit_length()))
