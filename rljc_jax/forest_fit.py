"""``fit_forest``: Fitted Q Iteration with a forest of joint trees re-grown as the targets change.

Each FQI iteration ``k`` (``docs/design.md`` §10):

1. targets ``y = r + gamma (1 - done) max_a' mean_b Q_b(s', a')`` from the forest of iteration
   ``k - 1`` (``y = r`` at ``k = 0``), the max exact in one action dimension
   (:func:`rljc_jax.forest.forest_max`);
2. every ``regrow_every``-th iteration (the others keep the structure), every tree is grown
   again from the root on its own sample of ``(s, a, y)`` (a bootstrap,
   drawn once from ``RLJCConfig.seed``) by RLJC's split search: the residuals ``y - mean`` of
   each joint class, the best perceptual or action test per aliased class, the t-test gate
   (section 3.4). The rounds of one growth split every aliased class of every tree at once,
   all trees in one ``vmap``-ped jitted call (:func:`rljc_jax.tree_growth.split_leaves` grows the
   stacked flat arrays on the device);
3. each leaf's value is the mean target of its samples.

Why re-grow: the structure then follows the current targets, as Extra-Trees and bagged
regression trees do in FQI, while every cut is still RLJC's significant best cut. Growing one
tree once, on its own fixed point (``rljc.fit``), keeps the structure that the first, poorer
value estimates chose; ``docs/studies/forests.md`` measures both.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Literal, NamedTuple, get_args

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from numpy.typing import ArrayLike

from . import _prep
from .forest import MaxPlan, forest_compatible, line_width, max_over_plan, max_over_rows, max_plan
from .forest_model import ForestStats, RLJCForest
from .learner import initial_capacity
from .qmodel import QModel
from .splits import (
    aliasing,
    bit_pass_chunk,
    choose_splits,
    chunk_for,
    entry_blocks,
    refine_orders,
    segment_orders,
)
from .tree import JointTree, TreeArrays, stack_capacity
from .tree_growth import refine_leaves, split_leaves
from .types import RLJCConfig, Transitions
from .word_store import (
    WordStore,
    empty_store,
    relations,
    row_chunks,
    store_buffer,
    store_round,
)
from .words import PAD_KEY

__all__ = [
    "CHOICES",
    "FOREST_CONFIG",
    "fit_forest",
    "grow_on_targets",
    "progress_line",
    "tree_samples",
]

Cuts = Literal["best", "random"]
SelfLoops = Literal["bootstrap", "stay"]
CHOICES = {"cuts": get_args(Cuts), "self_loops": get_args(SelfLoops)}
"""The values of ``fit_forest``'s string options (the first is the default)."""

FOREST_CONFIG = RLJCConfig(min_leaf_size=2, alpha=0.5, bonferroni=False, max_leaves=16384)
"""The default gate of a forest's trees: small leaves, a loose test (averaging over trees and
bootstraps pays for the variance of each; ``docs/studies/forests.md``)."""


SUBTRACT = True
"""Whether a growth scores its visual words by histogram subtraction (``word_store``), or by
full passes over every entry (``_bit_pass``: the single tree's search, whose sums the tests
that compare a growth with ``rj.fit`` bit for bit need)."""


MIN_SLOTS = 512
"""The fewest slots of a growth's word store (``word_store``; more when a round needs them):
each size is a compilation of the store's round, and a round's loops run over the slots it
uses, not the store's size."""


MIN_PVALUE_SLOTS = 256
"""The fewest segments a round's t-test runs on (:func:`pvalue_slots`)."""


COMPACT_FROM = 4096
"""A growth's rounds are compacted (:meth:`_Grower.grow`) from arrays of this many rows a
tree: smaller ones (the tests' databases) keep one size, so one compilation."""

MIN_COMPACT = 2048
"""The fewest rows a tree of a compacted growth's arrays (a power of two; each size is a
compilation of the rounds)."""

COMPACT_VMAP_ROWS = 1 << 15
"""Compacted rounds ``vmap`` all their trees up to this many rows in all (visual 10k's 10 trees
of 2,048 rows: a growth 3.96 -> 3.62 s against one tree after another)."""

NO_SAMPLE = np.iinfo(np.int32).max  # a padding row's sample: its leaf is never written


def pvalue_slots(n_aliased: int, num_segments: int) -> int:
    """The static size of a round's t-test (``choose_splits(test_size=)``): the aliased
    segments, as a power of two from :data:`MIN_PVALUE_SLOTS` (few compilations of the round),
    at most ``num_segments``. The test's tail (three ``lgamma`` and a continued fraction per
    segment) over all ``Lc`` slots was the largest part of a round at visual 10k."""
    want = max(MIN_PVALUE_SLOTS, 1 << (max(int(n_aliased), 1) - 1).bit_length())
    return min(want, int(num_segments))


def over_trees(f, *args, batch: int):
    """``f`` of each tree's slice of ``args`` (leading axis: the trees), stacked: ``vmap`` in
    batches of ``batch`` trees (:func:`tree_batch`), one batch after another (``lax.map``).
    ``None`` arguments stay ``None``."""
    n_trees = next(x.shape[0] for x in jax.tree_util.tree_leaves(args))
    if batch >= n_trees:
        return jax.vmap(f)(*args)
    # batch_size=1 would still vmap each tree alone (the batched scatters): a plain scan
    return jax.lax.map(lambda a: f(*a), args, batch_size=None if batch == 1 else batch)


SMALL_FOREST = 1 << 13
"""Below this many (tree, sample) rows a CPU growth ``vmap``s all its trees (:func:`tree_batch`)."""


def tree_batch(n_trees: int, n: int, sharded: bool = False) -> int:
    """Trees per ``vmap`` batch of the growth's kernels (:func:`over_trees`) for ``n_trees``
    trees of ``n`` samples each. All of them on an accelerator, when the trees are sharded over
    devices (each device then runs its share at once; a loop over a sharded axis would run it in
    turn) and for small forests (fewer than :data:`SMALL_FOREST` rows: the loop only adds
    steps). Otherwise one on the CPU, where a batch's scatters (the BIT pass's ``(slot, word)``
    accumulators, the segment sums) stop fitting in the cache and a ``vmap`` of ten trees runs
    2-3x slower than ten trees in turn (``docs/design.md`` §10)."""
    n_trees = max(int(n_trees), 1)
    if sharded or jax.default_backend() != "cpu" or n_trees * int(n) < SMALL_FOREST:
        return n_trees
    return 1


@jax.jit
def _leaf_means(y, leaf, zeros):
    """Per-tree ``float32[T, Lc]`` mean of ``y`` over each leaf (0 for empty leaves)."""

    def one(y, leaf, z):
        return z.at[leaf].add(y) / jnp.maximum(z.at[leaf].add(1.0), 1.0)

    return jax.vmap(one, in_axes=(0, 0, None))(y, leaf, zeros)


def _residuals(y, leaf, lc: int):
    count = jax.ops.segment_sum(jnp.ones_like(y), leaf, lc)
    mean = jax.ops.segment_sum(y, leaf, lc) / jnp.maximum(count, 1.0)
    return y - mean[leaf]


@partial(jax.jit, static_argnames=("num_segments", "vocab_size", "chunk", "batch", "blocks"))
def _bit_pass(y, leaf, entries, tau, min_leaf, start, acc, open_segments, *, num_segments: int,
              vocab_size: int, chunk: int, batch: int, blocks: int = 1):  # fmt: skip
    """One BIT pass of every tree (``vmap`` of ``splits.bit_pass_chunk``); ``blocks``: each
    tree's scatter in that many blocks (``splits.entry_blocks``, the same sums)."""

    def one(y, leaf, e_sample, e_word, acc, open_segments):
        return bit_pass_chunk(
            _residuals(y, leaf, num_segments), leaf, (e_sample, e_word), tau, min_leaf, start,
            acc, open_segments, num_segments=num_segments, vocab_size=vocab_size, chunk=chunk,
            blocks=blocks,
        )  # fmt: skip

    return over_trees(one, y, leaf, entries[0], entries[1], acc, open_segments, batch=batch)


class _Classes(NamedTuple):
    """The classes a growth's rounds search, per tree (leading axis ``T``; :func:`_round`)."""

    of: jax.Array  # int32[T, m]: each sample's class
    leaf: jax.Array  # int32[T, S]: each class's leaf id (Lc: no class)
    used: jax.Array  # int32[T]: classes in use (the next free one)


def _needed(searched, born, sibling, of):
    """``bool[m]``: the samples a round needs, those of the classes it searches
    (``searched bool[S]``) and of their siblings where the last round made them: a searched
    class's row may be its parent's minus its sibling's (``word_store``)."""
    sib = jnp.maximum(sibling, 0)
    return (searched | ((born >= 0) & searched[sib]))[of]


@partial(
    jax.jit,
    static_argnames=("vocab_size", "percept_splits", "action_splits", "bonferroni", "batch",
                     "test_size", "padded"),
)  # fmt: skip
def _round(trees, n_nodes, n_leaves, leaf, classes: _Classes, orders, y, bits, real, action,
           bit, tau, alpha, min_leaf, max_leaves, action_alpha, cuts, open_segments, *,
           vocab_size: int, percept_splits: bool, action_splits: bool, bonferroni: bool,
           batch: int, test_size: int | None = None, padded: bool = False):  # fmt: skip
    """One split round of every tree: residuals, split search (t-test inside), the room cap,
    growth of the flat arrays and the refinement of every sample's leaf and class and of the
    kept threshold orders. Returns the new state, the splits made per tree, the aliased count
    of the next round (which sizes its BIT passes), the samples the next round needs
    (:func:`_needed`; they size a compaction), and the round's ``(born, sibling)``
    (``word_store.relations``).

    The search runs on *classes* (:class:`_Classes`): each sample's class ``classes.of``
    among ``S`` slots, class ``c`` the leaf ``classes.leaf[c]``. Before the first compaction
    they are the leaves themselves (``S = Lc``); a compacted growth (:meth:`_Grower.grow`)
    keeps only the samples of the leaves that can still split, numbered afresh, and its last
    class (``S - 1``) holds the padding samples, never searched. A split's false child is the
    next free class (``classes.used``), numbered in class order; its leaf id comes from
    :func:`split_leaves`, which numbers the false children in leaf order, as ever.
    ``cuts``: ``None``, or (random cuts) ``float32[T, Lc, columns]`` uniform in ``[0, 1)``,
    drawn afresh each round, per leaf: each threshold column's one candidate per class
    (``choose_splits``). ``open_segments``: ``None``, or (fixed targets, every partition a
    candidate) each tree's classes to search ``bool[T, S]``; returned for the next round: the
    classes this round made or left room-capped. A class the round searched and did not split
    has the same data, so the same refused or absent candidate, in every later round of the
    growth: searching only the open ones gives the same trees."""
    lc = trees.node_of_leaf.shape[1]

    def one(tree, nn, nl, leaf, cls, orders, y, bits, real, action, bit, cuts, open_segments):
        ns = cls.leaf.shape[0]
        residual = _residuals(y, cls.of, ns)
        if cuts is not None:  # the draws of each class's leaf
            cuts = cuts[jnp.minimum(cls.leaf, lc - 1)]
        choice = choose_splits(
            residual, cls.of, bits, real, action, num_segments=ns,
            vocab_size=vocab_size, tau=tau, alpha=alpha, min_leaf_size=min_leaf,
            percept_splits=percept_splits, action_splits=action_splits, bonferroni=bonferroni,
            bit=bit, orders=orders, action_alpha=action_alpha, cuts=cuts,
            open_segments=open_segments, test_size=test_size,
        )  # fmt: skip
        ids = jnp.arange(ns, dtype=jnp.int32)
        cand = choice.accept & (ids < cls.used)
        # the room cap: the best scores first, ties to the lower leaf id (learner.select_best)
        split = _room_cap(cand, choice.score, max_leaves - nl, cls.leaf)
        at = jnp.where(split, cls.leaf, lc)  # each split class's leaf

        def on_leaves(x, fill):  # a per-class field at its class's leaf
            return jnp.full((lc,), fill, x.dtype).at[at].set(x, mode="drop")

        tree, nn, nl, split_node, new_leaf = split_leaves(
            tree, nn, nl, on_leaves(split, False), on_leaves(choice.kind, 0),
            on_leaves(choice.index, 0), on_leaves(choice.threshold, 0.0),
        )  # fmt: skip
        pad = cls.of == ns - 1 if padded else jnp.zeros_like(cls.of, bool)
        new = refine_leaves(tree, split_node, new_leaf, leaf, bits, real, action)
        new = jnp.where(pad, leaf, new)
        # each split class's false child: the next free class, in class order
        child = cls.used + jnp.cumsum(split.astype(jnp.int32)) - 1
        of = jnp.where(new != leaf, child[cls.of], cls.of)
        child_leaf = new_leaf[jnp.minimum(cls.leaf, lc - 1)]
        used = cls.used + jnp.sum(split.astype(jnp.int32))
        if orders is not None:
            orders = refine_orders(orders, cls.of, of, num_segments=ns)
        cls = _Classes(of, cls.leaf.at[jnp.where(split, child, ns)].set(child_leaf, mode="drop"),
                       used)  # fmt: skip
        born, sibling = relations(split, child, ns)
        if open_segments is not None:  # the split classes (both children), the capped ones
            open_segments = cand | ((ids >= used - jnp.sum(split)) & (ids < used))
        searched = aliasing(_residuals(y, of, ns), of, ns, tau, min_leaf, open_segments)[-1]
        n_needed = jnp.sum(_needed(searched, born, sibling, of).astype(jnp.int32))
        return (tree, nn, nl, new, cls, orders, jnp.sum(split), jnp.sum(searched), n_needed,
                open_segments, born, sibling)  # fmt: skip

    return over_trees(one, trees, n_nodes, n_leaves, leaf, classes, orders, y, bits, real,
                      action, bit, cuts, open_segments, batch=batch)  # fmt: skip


def _room_cap(cand, score, room, tie):
    """``bool[S]``: the candidates ``cand`` that fit in ``room`` more leaves, the best scores
    first, ties to the lower ``tie`` (each class's leaf id; ``learner.select_best``). The rank
    is sorted for only when the cap binds (``lax.cond``): a sort over the classes cost a fifth
    of a round and almost never changes the answer."""

    def capped(_):
        ids = jnp.arange(cand.shape[0], dtype=jnp.int32)
        key = jnp.where(cand, -score, jnp.inf)
        rank = jnp.zeros(cand.shape, jnp.int32).at[jnp.lexsort((tie, key))].set(ids)
        return cand & (rank < room)

    return jax.lax.cond(jnp.sum(cand.astype(jnp.int32)) > room, capped, lambda _: cand, None)


def _roots(low, high, n_trees: int, capacity: int) -> TreeArrays:
    """``T`` single-leaf trees (J_0) of one capacity, stacked (device arrays)."""
    root = JointTree.root(low, high, capacity=capacity)
    return TreeArrays(
        *(jnp.asarray(np.broadcast_to(getattr(root, k), (n_trees, *getattr(root, k).shape)))
          for k in JointTree.ARRAY_FIELDS)
    )  # fmt: skip


def tree_samples(key, n_trees: int, n: int, bootstrap: bool) -> jax.Array:
    """``int32[T, n]``: each tree's sample of the database (a bootstrap, or all of it)."""
    if not bootstrap:
        return jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (n_trees, n))
    return jax.random.randint(key, (n_trees, n), 0, n, dtype=jnp.int32)


def _take(x, idx):
    return None if x is None else x[idx]


def _host(tree):
    """``tree``'s arrays, whole: an array split over several processes' devices (a forest
    sharded over ``jax.distributed`` processes) is gathered from all of them onto every host
    (``process_allgather``: a collective, so every process calls it); any other is as it is."""

    def whole(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return multihost_utils.process_allgather(x, tiled=True)
        return x

    return jax.tree.map(whole, tree)


def _placer(sharding):
    """Where a forest fit puts its per-tree arrays: with ``sharding`` (of the tree axis), or
    left as they are."""
    return (lambda x: x) if sharding is None else partial(jax.device_put, device=sharding)


class _Grower:
    """The per-tree data of a forest fit and the growth of all trees from the root."""

    def __init__(self, prep, config: RLJCConfig, idx, low, high, sharding=None,
                 random_cuts: bool = False, action_mask=None,
                 subtract: bool | None = None):  # fmt: skip
        self.prep, self.config = prep, config
        self.place = place = _placer(sharding)
        self.bits, self.real = place(_take(prep.bits, idx)), place(_take(prep.real, idx))
        self.action = _take(prep.action, idx)
        if action_mask is not None and self.action is not None:
            # a column a tree may not test is a constant to its split search: no partition
            self.action = jnp.where(jnp.asarray(action_mask)[:, None, :], self.action, 0.0)
        self.action = place(self.action)
        self.n_trees, self.n = idx.shape
        self.sharded = sharding is not None
        self.batch = tree_batch(self.n_trees, self.n, sharded=self.sharded)
        self.capacity = initial_capacity(prep.n, config)
        self.lc = self.capacity // 2
        self.has_words = config.percept_splits and prep.bits is not None and prep.vocab_size > 0
        # the BIT search by histogram subtraction (word_store), or by the full passes
        # (_bit_pass) over the entry lists
        subtract = SUBTRACT if subtract is None else subtract
        self.stored = self.has_words and subtract
        full = self.has_words and not self.stored
        self.entries = place(_tree_entries(prep.bits, idx)) if full else None
        self.blocks = 1  # one tree at a time on the CPU: its scatter in cache-sized blocks
        if self.entries is not None and self.batch == 1 and jax.default_backend() == "cpu":
            self.blocks = entry_blocks(self.entries[0].shape[1])
        self.slots, self.min_slots = 0, MIN_SLOTS
        # compacted rounds (grow); the full passes read entry lists by sample position
        self.compact = self.entries is None
        self.compact_from, self.min_compact = COMPACT_FROM, MIN_COMPACT
        self.min_leaf_int = max(1, int(config.min_leaf_size))
        self.buffer = None  # the store's buffer (word_store.store_buffer), updated in place
        if self.stored:
            self.chunks = place(row_chunks(self.bits))
        # the rounds' leaf refinement tests words on the bitmaps where prepared (one load and
        # a shift, where an id row takes a binary search); the full passes read the id rows
        self.test_bits = self.bits
        if self.stored and prep.words is not None:
            self.test_bits = place(_take(prep.words, idx))
        columns = _columns(self.real, self.action, config.percept_splits, config.action_splits)
        self.n_columns = len(columns) if random_cuts else 0  # 0: every partition a candidate
        self.orders0 = None
        # the root's orders: every sample in segment 0, sorted by value (best cuts only: a
        # random cut's one partition per column needs no order)
        if columns and not random_cuts:
            root_segment = jnp.zeros((self.n_trees, self.n), jnp.int32)
            self.orders0 = jax.vmap(segment_orders)(jnp.stack(columns, axis=2), root_segment)
            self.orders0 = place(self.orders0)
        self.roots = place(_roots(low, high, self.n_trees, self.capacity))
        f32 = np.float32
        self.tau, self.alpha, self.min_leaf = jax.device_put(
            (f32(config.tau), f32(config.alpha), f32(config.min_leaf_size))
        )
        self.max_leaves = jnp.int32(min(config.max_leaves, self.lc))
        self.action_alpha = (
            None if config.action_alpha is None else jnp.float32(config.action_alpha)
        )

    def _store(self, prev: WordStore | None, need: int, ns: int) -> WordStore:
        """The store the round updates: ``prev`` (``None`` at a growth's start: the buffer
        emptied), unless ``need`` slots outgrow the buffer, which is then made anew (a power
        of two, from :data:`MIN_SLOTS`) and the store starts empty."""
        v = self.prep.vocab_size
        if need > self.slots:
            self.slots = max(self.min_slots, 1 << (max(need, 1) - 1).bit_length())
            self.buffer = self.place(store_buffer(self.n_trees, self.slots, v))
            prev = None
        if prev is None:
            prev = jax.tree.map(self.place, empty_store(self.buffer, v, ns))
        return prev

    def grow(self, y, key=None):
        """Trees grown from the root on targets ``y float32[T, n]``: ``(trees, n_nodes,
        n_leaves, leaf int32[T, n], rounds)``. ``key`` draws the random cuts (if any) of
        this growth, afresh each round: a class that a round leaves unsplit is offered new
        cuts in the next (measured against one draw per node in ``docs/studies/forests.md``).

        Once the samples a round needs (:func:`_needed`) fit in a quarter of the rounds'
        arrays, and those arrays hold at least ``compact_from`` (:data:`COMPACT_FROM`) rows
        a tree, the next rounds run on those samples only (:func:`_compact`: a power of two
        of rows, at least ``min_compact``, :data:`MIN_COMPACT`): a class the round will not
        search never splits again (the targets are fixed), so its samples' leaves are final.
        The same trees (their partitions: a float tie may swap a split's sides), in smaller
        rounds. Random cuts search every aliased class again, so they rarely compact."""

        t, c = self.n_trees, self.config
        if self.n_columns and key is None:
            raise ValueError("_Grower.grow: random cuts need a key")
        trees = self.roots
        n_nodes = self.place(jnp.ones((t,), jnp.int32))
        n_leaves = self.place(jnp.ones((t,), jnp.int32))
        leaf = self.place(jnp.zeros((t, self.n), jnp.int32))
        ns = self.lc
        classes = jax.tree.map(self.place, _Classes(
            leaf, jnp.broadcast_to(jnp.arange(ns, dtype=jnp.int32), (t, ns)),
            jnp.ones((t,), jnp.int32)))  # fmt: skip
        rows = _Rows(y, self.bits, self.chunks if self.stored else None, self.test_bits,
                     self.real, self.action, None)  # fmt: skip
        orders = self.orders0
        n_aliased, rounds, padded, full = 1, 0, False, None
        # fixed targets and every partition a candidate: a round searches only the classes
        # the last one made (``_round``); random cuts are drawn afresh for every class
        open_segments = None
        if not self.n_columns:
            open_segments = self.place(jnp.zeros((t, ns), bool).at[:, 0].set(True))
        born = sibling = prev = None
        if self.stored:
            born = sibling = self.place(jnp.full((t, ns), -1, jnp.int32))
        batch = self.batch
        while True:
            bit = None
            if self.stored:
                prev = self._store(prev, 2 * n_aliased, ns)
                bit, prev, _ = store_round(
                    rows.y, classes.of, open_segments, born, sibling, rows.bits, rows.chunks,
                    prev, self.tau, self.min_leaf, classes.leaf, num_segments=ns,
                    vocab_size=self.prep.vocab_size, slots=self.slots,
                )  # fmt: skip
                self.buffer = prev.hist  # the donated buffer, updated
            elif self.has_words:
                chunk = chunk_for(n_aliased, self.prep.vocab_size, ns)
                for start in range(0, max(n_aliased, 1), chunk):
                    bit = _bit_pass(
                        rows.y, leaf, self.entries, self.tau, self.min_leaf, np.int32(start),
                        bit, open_segments, num_segments=ns, vocab_size=self.prep.vocab_size,
                        chunk=chunk, batch=self.batch, blocks=self.blocks,
                    )  # fmt: skip
            cuts = None
            if self.n_columns:
                shape = (t, self.lc, self.n_columns)
                cuts = self.place(jax.random.uniform(jax.random.fold_in(key, rounds), shape))
            (trees, n_nodes, n_leaves, leaf, classes, orders, made, aliased, needed,
             open_segments, born, sibling) = _round(
                trees, n_nodes, n_leaves, leaf, classes, orders, rows.y, rows.test_bits,
                rows.real, rows.action, bit, self.tau, self.alpha, self.min_leaf,
                self.max_leaves, self.action_alpha, cuts, open_segments,
                vocab_size=self.prep.vocab_size, percept_splits=c.percept_splits,
                action_splits=c.action_splits, bonferroni=c.bonferroni, batch=batch,
                test_size=pvalue_slots(n_aliased, ns), padded=padded,
            )  # fmt: skip
            made, aliased, needed = np.asarray(
                jnp.stack([jnp.sum(made), jnp.max(aliased), jnp.max(needed)])
            ).tolist()
            if made:
                rounds += 1
            if made == 0 or rounds >= c.max_iterations:
                if full is not None:  # the last compacted samples' leaves
                    leaf = _scatter_leaves(full, rows.orig, leaf)
                return trees, n_nodes, n_leaves, leaf, rounds
            n_aliased = int(aliased)
            size = self._compacted_size(int(needed), leaf.shape[1])
            if size:
                full = leaf if full is None else _scatter_leaves(full, rows.orig, leaf)
                (rows, leaf, classes, orders, open_segments, born, sibling, slot) = _compact(
                    rows, leaf, classes, open_segments, born, sibling,
                    None if prev is None else prev.slot, self.tau, self.min_leaf,
                    size=size, num_classes=size // self.min_leaf_int + 1, leaf_slots=self.lc,
                    sort=self.orders0 is not None, config=(c.percept_splits, c.action_splits),
                )  # fmt: skip
                ns, padded = size // self.min_leaf_int + 1, True
                batch = self.compact_batch(size)
                if prev is not None:
                    prev = prev._replace(slot=slot)

    def compact_batch(self, size: int) -> int:
        """Trees per batch of compacted rounds of ``size`` rows: all of them while the
        forest's rows fit in :data:`COMPACT_VMAP_ROWS` (small arrays: a ``vmap`` saves the
        loop's per-tree launches), else as :func:`tree_batch` says."""
        if self.n_trees * size <= COMPACT_VMAP_ROWS:
            return self.n_trees
        return tree_batch(self.n_trees, size, sharded=self.sharded)

    def _compacted_size(self, needed: int, m: int) -> int:
        """The rows of the next rounds' arrays if they are to be compacted (else 0)."""
        if not self.compact or m < self.compact_from:
            return 0
        size = max(self.min_compact, 1 << (max(needed, 1) - 1).bit_length())
        return size if 4 * size <= m else 0


class _Rows(NamedTuple):
    """A growth's per-sample arrays, per tree (leading axis ``T``; ``None``: not used)."""

    y: jax.Array  # float32[T, m]: the targets
    bits: jax.Array | None  # int32[T, m, k]: word ids, the store's rows
    chunks: jax.Array | None  # int32[T, m]: their chunks (word_store.row_chunks)
    test_bits: jax.Array | None  # the rounds' word tests (bitmaps or id rows)
    real: jax.Array | None  # float32[T, m, d]
    action: jax.Array | None  # float32[T, m, a]
    orig: jax.Array | None  # int32[T, m]: each row's sample (None: row i is sample i)


@jax.jit
def _scatter_leaves(full, orig, leaf):
    """``full int32[T, n]`` with the compacted rows' leaves ``leaf int32[T, m]`` written at
    their samples ``orig`` (``NO_SAMPLE``: a padding row)."""
    return jax.vmap(lambda f, o, v: f.at[o].set(v, mode="drop"))(full, orig, leaf)


@partial(jax.jit, static_argnames=("size", "num_classes", "leaf_slots", "sort", "config"))
def _compact(rows: _Rows, leaf, classes: _Classes, open_segments, born, sibling, prev_slot, tau,
             min_leaf, *, size: int, num_classes: int, leaf_slots: int, sort: bool,
             config: tuple[bool, bool]):  # fmt: skip
    """The rows the next rounds need (:func:`_needed`), in their order, padded to ``size``
    per tree, and their classes numbered afresh in class order: ``num_classes`` of them, the
    last one the padding rows' (never searched: its targets are 0). Every per-class array
    (``open_segments``, ``born``, ``sibling``, the store's ``prev_slot``) follows the new
    numbers; the threshold orders are sorted again (``sort``) for the kept rows (``config``:
    whether percept and action components are split on, as for ``_columns``). A class slot that
    holds no class gets the leaf ``leaf_slots`` (the trees' ``Lc``: no leaf)."""
    pad_class = num_classes - 1

    def one(rows, leaf, cls, open_s, born, sibling, prev_slot):
        m, ns = leaf.shape[0], cls.leaf.shape[0]
        searched = aliasing(_residuals(rows.y, cls.of, ns), cls.of, ns, tau, min_leaf,
                            open_s)[-1]  # fmt: skip
        keep = _needed(searched, born, sibling, cls.of)
        n_keep = jnp.sum(keep.astype(jnp.int32))
        at = jnp.where(keep, jnp.cumsum(keep.astype(jnp.int32)) - 1, size)
        src = jnp.zeros((size,), jnp.int32).at[at].set(jnp.arange(m, dtype=jnp.int32),
                                                       mode="drop")  # fmt: skip
        pad = jnp.arange(size) >= n_keep
        # the classes of the kept rows, renumbered in class order
        kept = jnp.zeros((ns,), jnp.int32).at[cls.of].add(keep.astype(jnp.int32)) > 0
        new_id = jnp.where(kept, jnp.cumsum(kept.astype(jnp.int32)) - 1, -1)
        old = jnp.full((num_classes,), ns, jnp.int32).at[jnp.where(kept, new_id, num_classes)].set(
            jnp.arange(ns, dtype=jnp.int32), mode="drop")  # fmt: skip
        valid = old < ns
        safe = jnp.minimum(old, ns - 1)
        of = jnp.where(pad, pad_class, new_id[cls.of[src]])

        def renum(ids):  # class ids of the old numbering in the new one (-1: none)
            return jnp.where(valid & (ids[safe] >= 0), new_id[jnp.maximum(ids[safe], 0)], -1)

        out = {
            "leaf_of": jnp.where(valid, cls.leaf[safe], -1),
            "used": jnp.sum(kept.astype(jnp.int32)),
            "open": None if open_s is None else valid & open_s[safe],
            "born": renum(born), "sibling": renum(sibling),
            "slot": None if prev_slot is None else jnp.where(valid, prev_slot[safe], -1),
        }  # fmt: skip

        def take(x, fill):  # the kept rows of a per-row array, then padding
            if x is None:
                return None
            return jnp.where(pad.reshape((-1,) + (1,) * (x.ndim - 1)), fill, x[src])

        new_rows = _Rows(
            take(rows.y, 0.0), take(rows.bits, -1), take(rows.chunks, 0),
            take(rows.test_bits, 0), take(rows.real, 0.0), take(rows.action, 0.0),
            jnp.where(pad, NO_SAMPLE, src if rows.orig is None else rows.orig[src]),
        )  # fmt: skip
        return new_rows, jnp.where(pad, 0, leaf[src]), of, out

    new_rows, new_leaf, of, out = jax.vmap(one)(rows, leaf, classes, open_segments, born,
                                                 sibling, prev_slot)  # fmt: skip
    leaf_of = jnp.where(out["leaf_of"] >= 0, out["leaf_of"], leaf_slots)
    orders = None
    if sort:
        cols = _columns(new_rows.real, new_rows.action, *config)
        orders = jax.vmap(segment_orders)(jnp.stack(cols, axis=2), of)
    return (
        new_rows,
        new_leaf,
        _Classes(of, leaf_of, out["used"]),
        orders,
        out["open"],
        out["born"],
        out["sibling"],
        out["slot"],
    )


def grow_on_targets(prep, config: RLJCConfig, y, action_mask):
    """Trees grown from the root on fixed targets, one per row of ``action_mask bool[T, a]``
    (the components each may test), all on the whole database ``prep`` (``_prep.prepare``)
    with ``config``'s gate: one growth of :class:`_Grower`, as ``fit_forest`` grows its trees.
    Returns ``(leaf int32[T, n], n_leaves int[T], capacity)``, ``capacity`` bounding the
    leaf ids. ``y``: float32[n] (the same targets for every tree)."""
    low, high = _prep.check_action_bounds(np.asarray(prep.action), None, None)
    t = action_mask.shape[0]
    idx = jnp.broadcast_to(jnp.arange(prep.n, dtype=jnp.int32), (t, prep.n))
    grower = _Grower(prep, config, idx, low, high, action_mask=action_mask)
    y = jnp.broadcast_to(jnp.asarray(y, jnp.float32), (t, prep.n))
    _, _, n_leaves, leaf, _ = grower.grow(y)
    return leaf, np.asarray(n_leaves), grower.lc


def _tree_entries(bits, idx):
    """Each tree's present ``(position in its sample, word)`` pairs, in row order, padded
    (word ``-1``) to the longest tree: ``(int32[T, E], int32[T, E])``. Only the words a percept
    holds cost a scatter in the BIT passes (a canonical row is mostly padding)."""
    bits, idx = np.asarray(bits), np.asarray(_host(idx))
    present = (bits >= 0) & (bits < PAD_KEY)
    counts = present.sum(axis=1)
    length = int(max(1, counts[idx].sum(axis=1).max()))
    e_sample = np.zeros((idx.shape[0], length), np.int32)
    e_word = np.full((idx.shape[0], length), -1, np.int32)
    for b, rows in enumerate(idx):  # trees (a handful), not samples
        c = counts[rows]
        e_sample[b, : c.sum()] = np.repeat(np.arange(rows.size, dtype=np.int32), c)
        e_word[b, : c.sum()] = bits[rows][present[rows]]
    return jnp.asarray(e_sample), jnp.asarray(e_word)


def _columns(real, action, percept_splits: bool, action_splits: bool):
    """The threshold columns ``float32[T, m]`` a growth sorts (percept, then action)."""
    cols = []
    if percept_splits and real is not None:
        cols += [real[..., i] for i in range(real.shape[-1])]
    if action_splits and action is not None:
        cols += [action[..., i] for i in range(action.shape[-1])]
    return cols


def _next_rows(trees, next_bits, next_real, depth: int, width: int):
    """Every tree's compatible leaves at every next percept (``forest_compatible``), widening
    the rows until none overflows. Returns ``(rows int32[T, n, M], width)``. A count is exact
    unless the walk's stack (cut to the width) overflowed, when it reads just over the width,
    so a walk widens to the next power of two above the largest count, and at least twice."""
    cap = stack_capacity(depth)
    while True:
        rows, counts = forest_compatible(trees, next_bits, next_real, stack_cap=cap, width=width)
        most = int(jnp.max(counts))
        if most <= width:
            return rows, width
        width = max(2 * width, 1 << (most - 1).bit_length())


@jax.jit
def _targets(reward, done, v_next, gamma, idx, stay=None):
    """``float32[T, m]``: the FQI targets on each tree's sample ``idx int32[T, m]`` from the
    forest's max ``v_next float32[n]``. ``stay bool[n]``: the non-terminal self-loops, whose
    target is ``r / (1 - gamma)`` instead."""
    y = reward + jnp.where(done, 0.0, gamma * v_next)
    if stay is not None:
        y = jnp.where(stay, reward / (1.0 - gamma), y)
    return y[idx]


class _Structure(NamedTuple):
    """One growth's trees and what the value iterations reuse until the next growth."""

    trees: TreeArrays  # stacked, leading axis the trees
    n_nodes: jax.Array  # int32[T]
    n_leaves: jax.Array  # int32[T]
    leaf: jax.Array  # int32[T, m]: each tree's leaf of each of its samples
    rounds: int  # split rounds of the growth (bounds the depth)
    rows: jax.Array  # int32[T, n, M]: each tree's compatible leaves at the next percepts
    line: int | None  # several action components: the boxes on a line (``line_width``)
    plan: MaxPlan | None  # one component: the rows' bounds in action order (``max_plan``)


def fit_forest(
    data: Transitions,
    config: RLJCConfig | None = None,
    n_trees: int = 10,
    *,
    iterations: int = 40,
    regrow_every: int = 4,
    bootstrap: bool = True,
    cuts: Cuts = "best",
    self_loops: SelfLoops = "bootstrap",
    action_low: ArrayLike | None = None,
    action_high: ArrayLike | None = None,
    action_columns: Sequence[int] | None = None,
    warm_start: QModel | None = None,
    sharding: jax.sharding.Sharding | None = None,
    verbose: bool = False,
    callback: Callable[[ForestStats], None] | None = None,
) -> RLJCForest:
    """Learn a forest of joint classifiers and its Q function by Fitted Q Iteration with
    trees re-grown as the targets change (module docstring).

    Args:
      data: the database, as for :func:`rljc_jax.fit`.
      config: the trees' gate and the discount (default :data:`FOREST_CONFIG`); ``seed``
        draws the bootstraps and the random cuts; ``max_iterations`` caps the split rounds of
        one growth.
      n_trees: trees of the forest.
      iterations: FQI iterations.
      regrow_every: the trees are re-grown on iterations ``0, r, 2r, ...``; in between only
        the leaf values follow the targets (the structure and its compatible sets at the next
        percepts are kept, which makes those iterations cheap).
      bootstrap: each tree learns from a bootstrap of the database (else from all of it).
      cuts: ``"best"``: every partition of a threshold column is a candidate (RLJC's split
        search); ``"random"``: Extra-Trees' cuts (Geurts et al. 2006): each column's one
        candidate per class is the partition at a uniform random point between the class's
        smallest and largest value, drawn afresh in every round of every growth; the best
        column still faces the gate, and a class it refuses is offered new cuts in the next
        round. Visual words are scored as ever. A class has one candidate per column, so
        Bonferroni's ``m`` counts columns and words, not partitions. The choice for
        real-valued percepts (``docs/studies/forests.md``, random cuts).
      self_loops: how an interaction whose next percept equals its percept (a move a wall
        blocked) is valued: ``"bootstrap"``: like any other, ``r + gamma V(s')``;
        ``"stay"``: as the return of repeating it forever, ``r / (1 - gamma)``, what a
        memoryless deterministic policy gets if it ever takes that action there. Where the
        percept aliases the two sides of a glass wall, a blocked move then no longer feeds the
        aliased class's own value back into its target; with noisy moves a move blocked only
        some of the time is undervalued.
      action_low, action_high: the action box (default: the data's range).
      action_columns: the action components the trees may test (``None``: all of them). The
        others are never tested, so the forest's Q does not depend on them (its greedy action
        puts them at the middle of their range); :func:`rljc_jax.screen_actions` finds the
        components that matter.
      warm_start: a model (any :class:`rljc_jax.QModel`, e.g. the forest of an earlier
        refinement round) whose values ``V(s')`` at the next percepts start FQI: the first
        iteration's targets are ``r + gamma V(s')`` instead of ``r``, so fewer iterations
        reach the fixed point when that model is already close to it.
      sharding: a ``jax.sharding.Sharding`` of the tree axis, e.g.
        ``NamedSharding(Mesh(jax.devices(), ("trees",)), PartitionSpec("trees"))``: every
        per-tree array is placed with it, so each device grows its share of the trees; the
        database is replicated. ``n_trees`` must be a multiple of its device count. The result
        equals the one-device forest. Its devices may be those of several processes
        (``jax.distributed``, one per machine): each process runs the same fit on the whole
        database (host arrays), and each gets the whole forest (README, scale-out).
      verbose: one progress line per FQI iteration.
      callback: called with each iteration's :class:`ForestStats`.
    Returns:
      an :class:`~rljc_jax.forest_model.RLJCForest`.
    """
    config = FOREST_CONFIG if config is None else config
    _check_options(config, n_trees, iterations, regrow_every, cuts, self_loops, sharding)
    n_trees, place = int(n_trees), _placer(sharding)
    prep, host = _prep.prepare(data, discrete=False)
    low, high = _prep.check_action_bounds(host.action, action_low, action_high)
    columns, mask = _action_mask(action_columns, low.shape[0], n_trees)
    key = jax.random.key(config.seed)
    idx = place(tree_samples(key, n_trees, prep.n, bootstrap))
    grower = _Grower(prep, config, idx, low, high, sharding, random_cuts=cuts == "random",
                     action_mask=mask)  # fmt: skip
    stay = _prep.self_loops(prep) & ~prep.done if self_loops == "stay" else None
    gamma, low_d, high_d = jnp.float32(config.gamma), jnp.asarray(low), jnp.asarray(high)
    zeros = jnp.zeros((grower.lc,), jnp.float32)

    v_prev, width, history = None, 16, []
    if warm_start is None:
        y_b = place(prep.reward[idx])  # float32[T, m]: each tree's targets on its sample
    else:
        v_prev = jnp.asarray(_warm_values(warm_start, data.next_obs, prep.n))
        y_b = place(_targets(prep.reward, prep.done, v_prev, gamma, idx, stay))
    for k in range(int(iterations)):
        t0 = time.perf_counter()
        regrown = k % int(regrow_every) == 0
        if regrown:
            s, width = _grow(grower, y_b, jax.random.fold_in(jax.random.fold_in(key, 2), k),
                             low.shape[0], width)  # fmt: skip
        values = _leaf_means(y_b, s.leaf, zeros)
        if s.plan is not None:  # one component: the exact max from the growth's plan
            v_next = max_over_plan(values, s.plan, low_d, high_d)[0]
        else:
            v_next = max_over_rows(s.trees, values, s.rows, low_d, high_d, line=s.line)[0]
        stats = _iteration_stats(k, s, regrown, y_b, values, v_next, v_prev, t0)
        history.append(stats)
        if verbose:
            print(progress_line(stats), flush=True)
        if callback is not None:
            callback(stats)
        v_prev = v_next
        if k + 1 < iterations:
            y_b = place(_targets(prep.reward, prep.done, v_next, gamma, idx, stay))

    trees, values, n_nodes, n_leaves = _host((s.trees, values, s.n_nodes, s.n_leaves))
    return RLJCForest.from_device(
        trees, values, n_nodes, n_leaves, config=config, action_low=low, action_high=high,
        vocab_size=prep.vocab_size, real_dim=prep.real_dim, has_bits=prep.bits is not None,
        history=history, n_samples=prep.n, bootstrap=bootstrap, cuts=cuts, self_loops=self_loops,
        action_columns=columns,
    )  # fmt: skip


def _warm_values(model: QModel, next_obs, n: int) -> np.ndarray:
    """``float32[n]``: ``fit_forest(warm_start=model)``'s ``V(s')`` at the next percepts,
    refused in one line unless finite and of one value per interaction."""
    if not callable(getattr(model, "value", None)):
        raise TypeError(f"fit_forest: warm_start must be a model with .value (an rj.QModel), "
                        f"got {type(model).__name__}")  # fmt: skip
    v = np.asarray(model.value(next_obs), np.float32)
    if v.shape != (n,):
        raise ValueError(f"fit_forest: warm_start's values at the next percepts must have "
                         f"shape ({n},), got {v.shape}")  # fmt: skip
    if not np.all(np.isfinite(v)):
        raise ValueError(f"fit_forest: warm_start's values at the next percepts must be "
                         f"finite, got {int(np.sum(~np.isfinite(v)))} NaN or inf")  # fmt: skip
    return v


def _check_options(config, n_trees, iterations, regrow_every, cuts, self_loops, sharding):
    """``fit_forest``'s arguments, each refused with one line naming it."""
    if not isinstance(config, RLJCConfig):
        raise TypeError(f"config must be an RLJCConfig, got {type(config).__name__}")
    for name, v in (("n_trees", n_trees), ("iterations", iterations),
                    ("regrow_every", regrow_every)):  # fmt: skip
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"fit_forest: {name} must be an int >= 1, got {v!r}")
    for name, v in (("cuts", cuts), ("self_loops", self_loops)):
        if v not in CHOICES[name]:
            raise ValueError(f"fit_forest: {name} must be one of {CHOICES[name]}, got {v!r}")
    if sharding is not None and n_trees % len(sharding.device_set):
        raise ValueError(f"fit_forest: n_trees ({n_trees}) must be a multiple of the "
                         f"sharding's {len(sharding.device_set)} devices")  # fmt: skip


def _grow(grower: _Grower, y, key, action_dim: int, width: int) -> tuple[_Structure, int]:
    """Every tree grown again on its targets ``y float32[T, m]``, with the next percepts'
    compatible rows (``width``: the rows' starting width, returned widened as needed)."""
    prep = grower.prep
    trees, n_nodes, n_leaves, leaf, rounds = grower.grow(y, key)
    rows, width = _next_rows(trees, prep.walk_next_bits, prep.next_real, rounds + 1, width)
    line = line_width(trees, action_dim, rounds + 1) if action_dim > 1 else None
    plan = max_plan(trees, rows) if action_dim == 1 else None  # sorted once per growth
    return _Structure(trees, n_nodes, n_leaves, leaf, rounds, rows, line, plan), width


def _iteration_stats(k: int, s: _Structure, regrown: bool, y, values, v_next, v_prev, t0):
    change = float(jnp.max(jnp.abs(v_next - v_prev))) if v_prev is not None else float("nan")
    resvar = float(jnp.mean(jnp.var(y - jnp.take_along_axis(values, s.leaf, axis=1), axis=1)))
    return ForestStats(
        iteration=k,
        mean_leaves=float(jnp.mean(s.n_leaves)),
        rounds=s.rounds if regrown else 0,
        residual_variance=resvar,
        value_change=change,
        seconds=time.perf_counter() - t0,
    )


def _action_mask(action_columns, a: int, n_trees: int):
    """``(columns tuple | None, mask bool[T, a] | None)`` of ``fit_forest(action_columns=)``."""
    if action_columns is None:
        return None, None
    if not isinstance(action_columns, (list, tuple, np.ndarray)) or not all(
        isinstance(c, (int, np.integer)) and not isinstance(c, bool) for c in action_columns
    ):
        raise ValueError(f"fit_forest: action_columns must be a sequence of component ids, "
                         f"got {action_columns!r}")  # fmt: skip
    cols = [int(c) for c in action_columns]
    if any(not 0 <= c < a for c in cols) or len(set(cols)) != len(cols):
        raise ValueError(f"fit_forest: action_columns must be distinct ids in [0, {a}), got "
                         f"{list(action_columns)}")  # fmt: skip
    mask = np.zeros((n_trees, a), bool)
    mask[:, cols] = True
    return tuple(sorted(cols)), mask


def progress_line(s: ForestStats) -> str:
    return (
        f"fqi {s.iteration:4d}  leaves/tree {s.mean_leaves:8.1f}  rounds {s.rounds:3d}  "
        f"resvar {s.residual_variance:9.4g}  dV {s.value_change:9.4g}  {s.seconds:6.2f}s"
    )
