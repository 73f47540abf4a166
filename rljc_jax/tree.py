"""The joint classifier J as flat arrays, and the walks over it (paper sections 2.2, 3.2).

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
``true_child`` when the test holds. Every walk (leaf assignment, compatible leaves, decision path)
calls the one shared :func:`_test`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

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
    "assign_leaves",
    "compatible_leaves",
    "best_compatible",
    "decision_path",
    "word_bitmap",
    "bitmap_rows",
    "walk_stack",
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
        return JointTree(
            **{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        )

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

    def n_tests(self, kinds) -> int:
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


# --------------------------------------------------------------------------- the shared test
PAD_KEY = np.iinfo(np.int32).max  # padding in canonical rows: sorts after every id


def canonical_bits(bits):
    """Rows of word ids sorted ascending with padding last, as ``PAD_KEY`` (jittable).

    Every walk over the tree expects this form (the BIT test is a binary search); the public
    kernels below apply it themselves, so callers may pass ids in any order with -1 padding.
    """
    if bits is None:
        return None
    return jnp.sort(jnp.where(bits < 0, PAD_KEY, bits), axis=1)


def canonical_bits_host(bits):
    """NumPy twin of :func:`canonical_bits`."""
    if bits is None:
        return None
    return np.sort(np.where(bits < 0, PAD_KEY, bits), axis=1).astype(np.int32)


@partial(jax.jit, static_argnames=("vocab_size",))
def word_bitmap(bits, vocab_size: int):
    """The percepts as bitmaps ``uint32[n, ceil(vocab_size / 32)]`` (jittable): bit ``w % 32``
    of word ``w // 32`` is set when word ``w`` is present. ``bits`` are id rows in any order
    with -1 padding, repeats allowed; ids outside ``[0, vocab_size)`` are dropped (no test of
    a tree over that vocabulary asks for them).

    Every walk accepts this form in place of the id rows (the dtype tells them apart): a BIT
    test is then one load and a shift instead of a binary search over the row, about twice
    as fast a walk on the maze's visual percepts (368 ids a row).
    """
    n_words = max(1, -(-int(vocab_size) // 32))
    rows = canonical_bits(bits)
    n, k = rows.shape
    repeat = jnp.concatenate([jnp.zeros((n, 1), bool), rows[:, 1:] == rows[:, :-1]], axis=1)
    ok = (rows >= 0) & (rows < vocab_size) & ~repeat
    w = jnp.where(ok, rows, 0)
    bit = jnp.where(ok, jnp.left_shift(jnp.uint32(1), (w & 31).astype(jnp.uint32)), 0)
    sample = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], (n, k))
    # distinct bits of one word: their sum is their OR
    return jnp.zeros((n, n_words), jnp.uint32).at[sample, w >> 5].add(bit.astype(jnp.uint32))


def present_ids(rows: np.ndarray, limit: int = PAD_KEY) -> tuple[np.ndarray, np.ndarray]:
    """``(sample, id) int32[E]``: the ids in ``[0, limit)`` of id rows, row-major (each row's
    in its order): ``np.nonzero``'s order, by one boolean pick and a repeat in a third of its
    time. The default keeps every id of canonical rows (``PAD_KEY`` is padding)."""
    rows = np.asarray(rows, np.int32)
    valid = (rows >= 0) & (rows < limit)
    sample = np.repeat(np.arange(rows.shape[0], dtype=np.int32), valid.sum(axis=1))
    return sample, rows[valid]


def word_bitmap_host(rows: np.ndarray, vocab_size: int) -> np.ndarray:
    """NumPy twin of :func:`word_bitmap` for id rows (any order, repeats allowed, padding and
    ids outside ``[0, vocab_size)`` dropped): the same bitmaps, with no program to compile (a
    fit's database is prepared on the host). Each id sets bit ``id % 32`` of its row's word
    ``id // 32``: over ascending rows (canonical ones) the ids of one word are consecutive,
    one OR-reduction per word; other rows OR in place (``np.bitwise_or.at``, slower)."""
    n_words = max(1, -(-int(vocab_size) // 32))
    n = rows.shape[0]
    sample, ids = present_ids(rows, vocab_size)
    word = sample * np.int32(n_words) + (ids >> 5)  # the flat word of each id
    bit = np.left_shift(np.uint32(1), (ids & 31).astype(np.uint32))
    out = np.zeros(n * n_words, np.uint32)
    if word.size and np.all(word[1:] >= word[:-1]):
        first = np.flatnonzero(np.concatenate([[True], word[1:] != word[:-1]]))
        out[word[first]] = np.bitwise_or.reduceat(bit, first)
    else:
        np.bitwise_or.at(out, word, bit)
    return out.reshape(n, n_words)


def bitmap_rows(words) -> np.ndarray:
    """The inverse of :func:`word_bitmap` on the host: ``uint32[n, W]`` bitmaps -> id rows
    ``int32[n, k]``, ascending, ``-1`` padded (``k`` the most ids of a row, at least 1)."""
    words = np.ascontiguousarray(words, "<u4")  # little-endian: bit b of word w is id 32 w + b
    flags = np.unpackbits(words.view(np.uint8), axis=1, bitorder="little")
    counts = flags.sum(axis=1, dtype=np.int64)
    rows = np.full((words.shape[0], max(1, int(counts.max(initial=0)))), -1, np.int32)
    r, ids = np.nonzero(flags)
    rows[r, np.arange(r.size) - np.repeat(np.cumsum(counts) - counts, counts)] = ids
    return rows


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


def _word_rows(bits):
    """The walks' form of ``bits``: a :func:`word_bitmap` as it is, id rows made canonical."""
    if bits is None or bits.dtype == jnp.uint32:
        return bits
    return canonical_bits(bits)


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


def _test(tree: TreeArrays, node, bits_row, real_row, action_row):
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


def _is_percept_test(tree: TreeArrays, node):
    kind = tree.kind[node]
    return (kind == BIT) | (kind == REAL)


# --------------------------------------------------------------------------- leaf assignment
def _leaf_of(tree: TreeArrays, bits_row, real_row, action_row):
    """Descent J(s, a) for one sample: the leaf id it reaches."""

    def body(node):
        go_true = _test(tree, node, bits_row, real_row, action_row)
        return jnp.where(go_true, tree.true_child[node], tree.false_child[node])

    node = jax.lax.while_loop(lambda node: tree.kind[node] != LEAF, body, jnp.int32(0))
    return tree.leaf_id[node]


@jax.jit
def assign_leaves(tree: TreeArrays, bits, real, action):
    """Leaf id ``int32[n]`` of every (percept, action) pair; vmapped descent."""
    return jax.vmap(_leaf_of, in_axes=(None, 0, 0, 0))(tree, _word_rows(bits), real, action)


def _path_of(tree: TreeArrays, bits_row, real_row, action_row, max_depth: int):
    """Decision path: the nodes visited from the root to the leaf, ``-1`` padded."""

    def body(carry):
        node, path, i = carry
        path = path.at[i].set(node)
        go_true = _test(tree, node, bits_row, real_row, action_row)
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
        tree, _word_rows(bits), real, action, max_depth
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
        percept = _is_percept_test(tree, node)
        go_true = _test(tree, node, bits_row, real_row, None)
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
        tree, _word_rows(bits), real, cap, max_compat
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
        tree, values, _word_rows(bits), real, stack_cap
    )


# --------------------------------------------------------------------------- incremental updates
def _refine_leaf(tree: TreeArrays, split_node, new_leaf, leaf, bits_row, real_row, action_row):
    """Leaf of one sample after the splits of one iteration, from its leaf before them.

    ``split_node[l]`` is the node that replaced leaf ``l`` (or -1), ``new_leaf[l]`` the leaf id
    of its false child (the true child keeps ``l``).
    """
    node = split_node[leaf]
    go_true = _test(tree, jnp.maximum(node, 0), bits_row, real_row, action_row)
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
    percept = jax.vmap(lambda nd: _is_percept_test(tree, nd))(jnp.maximum(node, 0))
    go_true = jax.vmap(lambda nd: _test(tree, nd, bits_row, real_row, None))(jnp.maximum(node, 0))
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
