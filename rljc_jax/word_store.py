"""The BIT candidates of a forest's growth by histogram subtraction (``docs/design.md`` §10).

A growth splits its classes on fixed targets ``y``, so a class's ``(word, count, sum)``
histogram (per visual word: the samples of the class that hold it and the sum of their
centred targets) never changes once the class exists. A round therefore needs it only for the
classes the previous round made, and of each split's two children only the smaller one is
counted: the larger one's histogram is its parent's minus its sibling's (LightGBM's histogram
subtraction). The histograms of the classes a round searched stay in a *store* of slots, the
next round's parents.

Per tree and round (all trees at once, ``vmap``):

- every searched class (aliased and open, as ``splits.choose_splits`` sees it) gets a slot; so
  does the smaller sibling of a searched larger child whose parent is in the store;
- a slot is *derived* (its parent's row, moved to its own centre, minus its sibling's
  entries), *kept* (a class the last round left unchanged: its own row), or *counted*: only the
  samples of the counted classes are scatter-added, each row of word ids cut into chunks of
  :data:`ROW_CHUNK` ids, in a loop over blocks of :data:`QUERY_BLOCK` chunks that runs as many
  steps as those samples need, so the round's cost follows the classes it counts, not the
  database. A counted sample adds ``(1, its centred target)`` to its class's row (the values
  :func:`rljc_jax.splits._bit_candidates` adds, in the same order: the same sums) and, if its
  class is the smaller sibling of a derived one, ``(-1, -(y - that class's centre))`` to the
  sibling's row;
- every row is thus about its own class's centre, which the store keeps per slot (a derived
  row's parent is moved from the centre it was stored about).

The candidates are those of :func:`rljc_jax.splits.bit_search` up to the order of float sums
(tested against the NumPy oracle, ``tests/test_word_store.py``).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .splits import aliasing, between_ss, bit_init
from .words import PAD_KEY

__all__ = [
    "ROW_CHUNK", "QUERY_BLOCK", "SLOT_BLOCK", "WordStore", "empty_store", "relations",
    "row_chunks", "store_buffer", "store_round",
]  # fmt: skip

ROW_CHUNK = 32  # word ids per chunk of a sample's row (the unit of the counted scatter)
QUERY_BLOCK = 1 << 10  # chunks per step of the counted scatter (32,768 entries)
SLOT_BLOCK = 16  # slots per step of the loops that start and score the rows


class WordStore(NamedTuple):
    """The histograms of the classes a round searched, per tree (leading axis ``T``)."""

    hist: jax.Array  # float32[T, (S + SLOT_BLOCK) * V, 2]: (count, sum of y - centre) per cell
    slot: jax.Array  # int32[T, ns]: each class's slot (-1: not stored)
    centre: jax.Array  # float32[T, S + SLOT_BLOCK]: the centre of each slot's class


def row_chunks(rows):
    """``int32[..., n]``: the chunks of :data:`ROW_CHUNK` ids of each row of word ids
    ``rows int32[..., n, k]`` (padding ``-1`` or ``PAD_KEY``)."""
    present = (rows >= 0) & (rows < PAD_KEY)
    return (jnp.sum(present, axis=-1, dtype=jnp.int32) + ROW_CHUNK - 1) // ROW_CHUNK


def store_buffer(n_trees: int, slots: int, vocab_size: int):
    """A ``hist`` buffer of ``slots`` slots; its rows run :data:`SLOT_BLOCK` past the slots
    (the loops' last block)."""
    return jnp.zeros((n_trees, (slots + SLOT_BLOCK) * vocab_size, 2), jnp.float32)


def empty_store(hist, vocab_size: int, num_segments: int) -> WordStore:
    """The store in buffer ``hist`` (:func:`store_buffer`) holding nothing: every class is
    counted in the next round."""
    t, rows = hist.shape[0], hist.shape[1] // vocab_size
    return WordStore(hist, jnp.full((t, num_segments), -1, jnp.int32), jnp.zeros((t, rows)))


def relations(split, new_leaf, num_segments: int):
    """``(born, sibling) int32[ns]`` of one round's splits (``split bool[Lc]``, ``new_leaf``
    as :func:`rljc_jax.tree_growth.split_leaves` returns it): each class's parent (the leaf id it
    split from; -1 for a class the round left unchanged) and the other child of that split."""
    lc = split.shape[0]
    ids = jnp.arange(lc, dtype=jnp.int32)
    true_at = jnp.where(split, ids, num_segments)
    false_at = jnp.where(split, new_leaf, num_segments)
    born = jnp.full((num_segments,), -1, jnp.int32)
    born = born.at[true_at].set(ids, mode="drop").at[false_at].set(ids, mode="drop")
    sibling = jnp.full((num_segments,), -1, jnp.int32)
    sibling = sibling.at[true_at].set(new_leaf, mode="drop").at[false_at].set(ids, mode="drop")
    return born, sibling


def _plan(searched, born, sibling, size, prev_slot, tie, slots: int):
    """Each class's role in the round: ``(slot, mode, source, partner, n_slots, counted)``,
    all ``[ns]`` but the count: its slot (-1: none), mode 0 counted / 1 kept / 2 derived, the
    previous store's slot it reads (kept, derived), the slot of its sibling (derived) and
    whether its samples are scattered. ``size``: the class's entries (the smaller child of a
    pair is counted; ties: the true child, the lower ``tie``, each class's leaf id)."""
    p = jnp.maximum(born, 0)
    parent_slot = jnp.where(born >= 0, prev_slot[p], -1)
    sib = jnp.maximum(sibling, 0)
    own_slot = jnp.where(born < 0, prev_slot, -1)
    larger = (size > size[sib]) | ((size == size[sib]) & (tie > tie[sib]))
    derived = searched & (born >= 0) & (parent_slot >= 0) & larger
    kept = searched & (own_slot >= 0)
    partner_of = derived[sib] & (born >= 0)  # the smaller sibling of a derived class
    need = searched | partner_of
    rank = jnp.cumsum(need.astype(jnp.int32)) - 1
    slot = jnp.where(need & (rank < slots), rank, -1)
    mode = jnp.where(derived, 2, jnp.where(kept, 1, 0))
    source = jnp.where(derived | partner_of, parent_slot, jnp.where(kept, own_slot, -1))
    partner = jnp.where(derived, slot[sib], -1)
    counted = need & ~derived & ~kept
    return slot, mode, source, partner, jnp.sum(need.astype(jnp.int32)), counted


def _scatter_rows(hist, rows, chunks, slots_of, updates, vocab_size: int, steps):
    """``hist`` plus, for every sample with ``chunks[i] > 0`` (its row's chunk count, 0 for
    samples not counted), ``updates[i, j]`` at ``(slots_of[i, j], word)`` (``j`` = 0, 1; slot
    -1: none) for each word of its row ``rows[i]`` (ascending ids, padding ``>= vocab_size``
    last): the samples in order, then their words, as one list of chunks walked in ``steps``
    blocks of :data:`QUERY_BLOCK`."""
    n, k = rows.shape
    ends = jnp.cumsum(chunks)  # inclusive: chunk q belongs to the first sample whose end > q
    total = ends[-1]
    lane = jnp.arange(ROW_CHUNK, dtype=jnp.int32)
    size = hist.shape[0]

    def step(b, hist):
        q = b * QUERY_BLOCK + jnp.arange(QUERY_BLOCK, dtype=jnp.int32)
        s = jnp.minimum(jnp.searchsorted(ends, q, side="right"), n - 1).astype(jnp.int32)
        j = q - (ends[s] - chunks[s])  # the chunk's rank within its row
        pos = j[:, None] * ROW_CHUNK + lane[None, :]  # [Q, ROW_CHUNK]
        word = rows[s[:, None], jnp.minimum(pos, k - 1)]
        ok = (q < total)[:, None] & (pos < k) & (word >= 0) & (word < vocab_size)
        slot = slots_of[s]  # [Q, 2]
        cell = jnp.where(ok[..., None] & (slot[:, None, :] >= 0),
                         slot[:, None, :] * vocab_size + word[..., None], size)  # fmt: skip
        u = jnp.broadcast_to(updates[s][:, None], (QUERY_BLOCK, ROW_CHUNK, 2, 2))
        return hist.at[cell.reshape(-1)].add(u.reshape(-1, 2), mode="drop")

    return jax.lax.fori_loop(0, steps, step, hist)


def _plan_tree(y, segment, open_segments, born, sibling, chunks, prev_slot, tie, tau, min_leaf,
               *, num_segments: int, slots: int):  # fmt: skip
    """One tree's plan of the round (module docstring): per class and per slot, what the
    fill does; and the counts that size its loops."""
    ns = num_segments
    # the residuals and the aliasing test exactly as the split search computes them
    count0 = jax.ops.segment_sum(jnp.ones_like(y), segment, ns)
    residual = y - (jax.ops.segment_sum(y, segment, ns) / jnp.maximum(count0, 1.0))[segment]
    count, centred, seg_sum, _, _, searched = aliasing(
        residual, segment, ns, tau, min_leaf, open_segments
    )
    # each class's centre, read from its first sample (any fixed value per class would do)
    n = y.shape[0]
    first = jax.ops.segment_min(jnp.arange(n, dtype=jnp.int32), segment, ns)
    centre = (y - centred)[jnp.clip(first, 0, n - 1)]
    size = jax.ops.segment_sum(chunks, segment, ns)
    slot, mode, source, partner, n_slots, counted = _plan(
        searched, born, sibling, size, prev_slot, tie, slots
    )
    # a counted sample adds (1, its centred target) to its class's row and, if its class is
    # the smaller sibling of a derived one, (-1, -(y - that class's centre)) to the sibling's
    sib = jnp.maximum(sibling, 0)
    to_sibling = counted & (source >= 0)  # a counted class with a parent slot: a partner
    second = jnp.where(to_sibling, slot[sib], -1)
    slots_of = jnp.stack([slot, second], axis=1)[segment]  # [n, 2]
    c_sib = centre[sib][segment]
    updates = jnp.stack(
        [jnp.stack([jnp.ones_like(y), centred], axis=1),
         jnp.stack([-jnp.ones_like(y), -(y - c_sib)], axis=1)], axis=1,
    )  # fmt: skip
    chunk_of = jnp.where(counted[segment], chunks, 0)
    # per slot: its class's fields (``ns``: a slot no class holds)
    rows_at = jnp.where(slot >= 0, slot, slots + SLOT_BLOCK)
    cls = (
        jnp.full((slots + SLOT_BLOCK,), ns, jnp.int32)
        .at[rows_at]
        .set(jnp.arange(ns, dtype=jnp.int32), mode="drop")
    )
    pad = lambda x, fill: jnp.concatenate([x, jnp.full((1,), fill, x.dtype)])  # noqa: E731
    per_slot = {
        "mode": pad(mode, 0)[cls], "source": pad(source, -1)[cls],
        "searched": pad(searched, False)[cls], "count": pad(count, 0.0)[cls],
        "seg_sum": pad(seg_sum, 0.0)[cls], "centre": pad(centre, 0.0)[cls],
    }  # fmt: skip
    per_class = {"searched": searched, "slot": slot, "slots_of": slots_of,
                 "updates": updates, "chunk_of": chunk_of}  # fmt: skip
    sizes = jnp.stack([n_slots, jnp.sum(chunk_of)])
    return per_class, per_slot, sizes


def _fill_tree(pc, ps, rows, prev_hist, prev_centre, hist, min_leaf, blocks, steps, *,
               vocab_size: int, slots: int):  # fmt: skip
    """One tree's histograms and BIT candidates from its plan (:func:`_plan_tree`); ``blocks``
    and ``steps`` (the most slot blocks and chunk blocks of any tree) bound the loops."""
    v = vocab_size
    width = SLOT_BLOCK * v
    prev_rows = prev_hist.reshape(-1, v, 2)

    def start(b, hist):  # derived: the parent's row about the class's centre; kept: its own
        take = lambda x: jax.lax.dynamic_slice(x, (b * SLOT_BLOCK,), (SLOT_BLOCK,))  # noqa: E731
        md, src = take(ps["mode"]), jnp.clip(take(ps["source"]), 0, slots)
        parent = prev_rows[src]
        shift = (take(ps["centre"]) - prev_centre[src])[:, None]
        moved = jnp.stack([parent[..., 0], parent[..., 1] - parent[..., 0] * shift], axis=-1)
        row = jnp.where((md == 2)[:, None, None], moved,
                        jnp.where((md == 1)[:, None, None], parent, 0.0))  # fmt: skip
        return jax.lax.dynamic_update_slice(hist, row.reshape(width, 2), (b * width, 0))

    hist = jax.lax.fori_loop(0, blocks, start, hist)
    hist = _scatter_rows(hist, rows, pc["chunk_of"], pc["slots_of"], pc["updates"], v, steps)
    as_f = lambda x: jax.lax.bitcast_convert_type(x, jnp.float32)  # noqa: E731

    def score(b, fields):
        r0 = b * SLOT_BLOCK
        take = lambda x: jax.lax.dynamic_slice(x, (r0,), (SLOT_BLOCK,))  # noqa: E731
        row = jax.lax.dynamic_slice(hist, (r0 * v, 0), (width, 2)).reshape(SLOT_BLOCK, v, 2)
        cnt, sm = row[..., 0], row[..., 1]
        total, ssum = take(ps["count"])[:, None], take(ps["seg_sum"])[:, None]
        valid = (cnt >= min_leaf) & (total - cnt >= min_leaf) & take(ps["searched"])[:, None]
        sc = jnp.where(valid, between_ss(cnt, sm, total, ssum), -jnp.inf)
        best = jnp.max(sc, axis=1)
        iota = jnp.arange(v, dtype=jnp.int32)[None, :]
        word = jnp.min(jnp.where(sc == best[:, None], iota, v), axis=1)
        i, wc = jnp.arange(SLOT_BLOCK), jnp.minimum(word, v - 1)
        out = jnp.stack([best, as_f(word), cnt[i, wc], sm[i, wc],
                         as_f(valid.sum(axis=1).astype(jnp.int32))], axis=1)  # fmt: skip
        return jax.lax.dynamic_update_slice(fields, out, (r0, 0))

    fields = jnp.zeros((slots + SLOT_BLOCK, 5), jnp.float32)
    fields = jax.lax.fori_loop(0, blocks, score, fields)
    searched, slot = pc["searched"], pc["slot"]
    got = fields[jnp.where(searched & (slot >= 0), slot, slots + SLOT_BLOCK - 1)]
    as_i = lambda x: jax.lax.bitcast_convert_type(x, jnp.int32)  # noqa: E731
    bit = (got[:, 0], as_i(got[:, 1]), got[:, 2], got[:, 3], as_i(got[:, 4]))
    init = bit_init(searched.shape[0])
    return tuple(jnp.where(searched, f, i) for f, i in zip(bit, init, strict=True)), hist


@partial(jax.jit, static_argnames=("num_segments", "vocab_size", "slots"), donate_argnums=(9,))
def store_round(y, segment, open_segments, born, sibling, rows, chunks, prev: WordStore, tau,
                hist, min_leaf, tie=None, *, num_segments: int, vocab_size: int,
                slots: int):  # fmt: skip
    """One round's BIT candidates of every tree (``[T, ns]`` each, as
    :func:`rljc_jax.splits.bit_search` returns them) and the new store, written into ``hist``
    (donated: the previous round's ``prev.hist`` is read, not written). Also returns the
    slots the round used (the most of any tree).

    Args: ``y float32[T, n]`` the growth's targets, ``segment int32[T, n]`` each sample's class,
    ``open_segments bool[T, ns]`` or None, ``born, sibling int32[T, ns]`` (:func:`relations`
    of the last round; all -1 before the first), ``rows int32[T, n, k]`` the samples' word ids
    (ascending, padding last), ``chunks int32[T, n]`` each row's chunks of :data:`ROW_CHUNK`
    ids, ``prev`` the last round's store (its ``slot`` all -1 when it holds nothing), ``hist``
    a buffer of the store's shape. ``slots`` must hold twice the searched classes of a tree.
    ``tie int32[T, ns]``: each class's leaf id, where ``segment`` numbers the classes otherwise
    (a compacted growth, ``forest_fit``; default: the class ids themselves); it breaks the
    size ties of a pair's two children.
    """
    t = segment.shape[0]
    if open_segments is None:
        open_segments = jnp.ones((t, num_segments), bool)
    if tie is None:
        tie = jnp.broadcast_to(jnp.arange(num_segments, dtype=jnp.int32), (t, num_segments))
    plan = partial(_plan_tree, num_segments=num_segments, slots=slots)
    pc, ps, sizes = jax.vmap(plan, in_axes=(0,) * 8 + (None, None))(
        y, segment, open_segments, born, sibling, chunks, prev.slot, tie, tau, min_leaf
    )
    most = jnp.max(sizes, axis=0)  # the loops run the same steps for every tree
    blocks = (most[0] + SLOT_BLOCK - 1) // SLOT_BLOCK
    steps = (most[1] + QUERY_BLOCK - 1) // QUERY_BLOCK
    fill = partial(_fill_tree, vocab_size=vocab_size, slots=slots)
    bit, hist = jax.vmap(fill, in_axes=(0,) * 6 + (None,) * 3)(
        pc, ps, rows, prev.hist, prev.centre, hist, min_leaf, blocks, steps
    )
    return bit, WordStore(hist, pc["slot"], ps["centre"]), most[0]
