"""The BIT candidates of a forest's growth by histogram subtraction (``docs/design.md`` §10).

A growth splits its classes on fixed targets ``y``, so a class's ``(word, count, sum)``
histogram (per visual word: the samples of the class that hold it and the sum of their
centred targets) never changes once the class exists. A round therefore needs it only for the
classes the previous round made, and of each split's two children only the smaller one is
counted: the larger one's histogram is its parent's minus its sibling's (LightGBM's histogram
subtraction). The histograms of the classes a round searched stay in a *store* of slots, the
next round's parents.

Per tree and round (all trees at once, ``vmap``):

- every searched class (aliased and open, as ``splits.choose_splits`` sees it) holds a slot;
  so does the smaller sibling of a searched larger child whose parent is in the store;
- a class is *derived* (it takes its parent's slot and row in place, and its sibling's
  entries are subtracted there), *kept* (a class the last round left unchanged: its own slot
  and row), or *counted* (a fresh slot, from those no class holds any longer, zeroed): only the
  samples of the counted classes are scatter-added, each row of word ids cut into chunks of
  :data:`ROW_CHUNK` ids, in a loop over blocks of :data:`QUERY_BLOCK` chunks that runs as many
  steps as those samples need, so the round's cost follows the classes it counts, not the
  database. A counted sample adds ``(1, its centred target)`` to its class's row (the values
  :func:`rljc_jax.splits._bit_candidates` adds, in the same order: the same sums) and, if its
  class is the smaller sibling of a derived one, ``(-1, -(y - that row's centre))`` to the
  sibling's row;
- a row stays about the centre its slot was counted about, which the store keeps per slot;
  the score moves each row to its class's centre as it reads it. So a round writes only the
  rows it counts and reads each searched row once; the store's one buffer is donated to every
  round.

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
    centre: jax.Array  # float32[T, S + SLOT_BLOCK]: the centre each slot's row is about


def row_chunks(rows):
    """``int32[..., n]``: the chunks of :data:`ROW_CHUNK` ids of each row of word ids
    ``rows int32[..., n, k]`` (padding ``-1`` or ``PAD_KEY``)."""
    present = (rows >= 0) & (rows < PAD_KEY)
    return (jnp.sum(present, axis=-1, dtype=jnp.int32) + ROW_CHUNK - 1) // ROW_CHUNK


def store_buffer(n_trees: int, slots: int, vocab_size: int):
    """A ``hist`` buffer of ``slots`` slots; its rows run :data:`SLOT_BLOCK` past the slots
    (scratch rows for the loops' padding)."""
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


def _listed(mask, values, size: int, fill):
    """``values[mask]`` in order, padded with ``fill`` to ``size``; and each element's place
    in that list (``rank``, meaningful where ``mask``)."""
    rank = jnp.cumsum(mask.astype(jnp.int32)) - 1
    out = jnp.full((size,), fill, values.dtype)
    return out.at[jnp.where(mask, rank, size)].set(values, mode="drop"), rank


def _plan(searched, born, sibling, size, prev_slot, tie, slots: int):
    """Each class's role in the round: ``(slot, derived, kept, partner_of, counted)``, all
    ``[ns]``. A derived class (the larger child of a split whose parent is stored) takes its
    parent's slot and row in place; a kept class (searched again, unchanged) keeps its own; a
    counted class (every other class to search, and the smaller sibling of a derived one)
    takes a free slot. ``size``: the class's entries (the smaller child of a pair is counted;
    ties: the true child, the lower ``tie``, each class's leaf id)."""
    p = jnp.maximum(born, 0)
    parent_slot = jnp.where(born >= 0, prev_slot[p], -1)
    sib = jnp.maximum(sibling, 0)
    own_slot = jnp.where(born < 0, prev_slot, -1)
    larger = (size > size[sib]) | ((size == size[sib]) & (tie > tie[sib]))
    derived = searched & (born >= 0) & (parent_slot >= 0) & larger
    kept = searched & (own_slot >= 0)
    partner_of = derived[sib] & (born >= 0)  # the smaller sibling of a derived class
    counted = (searched | partner_of) & ~derived & ~kept
    held_slot = jnp.where(derived, parent_slot, jnp.where(kept, own_slot, -1))
    held = jnp.zeros((slots,), bool).at[held_slot].set(True, mode="drop")
    free, _ = _listed(~held, jnp.arange(slots, dtype=jnp.int32), slots, -1)
    rank = jnp.cumsum(counted.astype(jnp.int32)) - 1
    fresh = jnp.where(counted, free[jnp.clip(rank, 0, slots - 1)], -1)
    slot = jnp.where(derived | kept, held_slot, fresh)
    return slot, derived, kept, partner_of, counted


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


def _plan_tree(y, segment, open_segments, born, sibling, chunks, prev_slot, prev_centre, tie,
               tau, min_leaf, *, num_segments: int, slots: int):  # fmt: skip
    """One tree's plan of the round (module docstring): per class what the scatter adds, the
    slots to zero and to score, each slot's centre, and the counts that size the loops."""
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
    slot, derived, kept, partner_of, counted = _plan(
        searched, born, sibling, size, prev_slot, tie, slots
    )
    # a counted row is about its class's centre; a derived or kept row stays about the centre
    # its slot was counted about
    rows = slots + SLOT_BLOCK
    slot_centre = prev_centre.at[jnp.where(counted, slot, rows)].set(centre, mode="drop")
    # a counted sample adds (1, its centred target) to its class's row and, if its class is
    # the smaller sibling of a derived one, (-1, -(y - the derived row's centre)) to that row
    sib = jnp.maximum(sibling, 0)
    second = jnp.where(partner_of, slot[sib], -1)
    slots_of = jnp.stack([slot, second], axis=1)[segment]  # [n, 2]
    c_sib = slot_centre[jnp.clip(second, 0, rows - 1)][segment]
    updates = jnp.stack(
        [jnp.stack([jnp.ones_like(y), centred], axis=1),
         jnp.stack([-jnp.ones_like(y), -(y - c_sib)], axis=1)], axis=1,
    )  # fmt: skip
    chunk_of = jnp.where(counted[segment], chunks, 0)
    # the slots to zero (counted) and to score (searched), in class order; padding: the
    # scratch row ``slots``
    zero, _ = _listed(counted, slot, rows, slots)
    scored, rank = _listed(searched, slot, rows, slots)
    # per scored position: its class's fields
    at = jnp.where(searched, rank, rows)
    per = lambda x, fill: jnp.full((rows,), fill, x.dtype).at[at].set(x, mode="drop")  # noqa: E731
    shift = centre - slot_centre[jnp.clip(slot, 0, rows - 1)]
    per_pos = {"slot": scored, "count": per(count, 0.0), "seg_sum": per(seg_sum, 0.0),
               "shift": per(shift, 0.0), "valid": per(searched & (slot >= 0), False)}  # fmt: skip
    per_class = {"searched": searched, "slot": slot, "slots_of": slots_of,
                 "updates": updates, "chunk_of": chunk_of, "rank": rank}  # fmt: skip
    n_counted = jnp.sum(counted.astype(jnp.int32))
    n_searched = jnp.sum(searched.astype(jnp.int32))
    n_slots = n_counted + jnp.sum((derived | kept).astype(jnp.int32))
    sizes = jnp.stack([n_counted, n_searched, jnp.sum(chunk_of), n_slots])
    return per_class, per_pos, zero, slot_centre, sizes


def _zero_tree(hist, zero, n_zero, *, vocab_size: int):
    """One tree's rows ``zero[:n_zero]`` set to zeros (the counted classes' fresh slots)."""
    row = jnp.zeros((vocab_size, 2), jnp.float32)

    def one(i, hist):
        return jax.lax.dynamic_update_slice(hist, row, (zero[i] * vocab_size, 0))

    return jax.lax.fori_loop(0, n_zero, one, hist)


def _score_tree(pc, pp, hist, min_leaf, blocks, *, vocab_size: int, slots: int):
    """One tree's BIT candidates from its filled rows (``[ns]`` each, as
    :func:`rljc_jax.splits.bit_search` returns them): the scored slots in blocks of
    :data:`SLOT_BLOCK`, each row moved to its class's centre as it is read."""
    v, rows = vocab_size, slots + SLOT_BLOCK
    table = hist.reshape(rows, v, 2)
    as_f = lambda x: jax.lax.bitcast_convert_type(x, jnp.float32)  # noqa: E731

    def score(b, fields):
        r0 = b * SLOT_BLOCK
        take = lambda x: jax.lax.dynamic_slice(x, (r0,), (SLOT_BLOCK,))  # noqa: E731
        ids = take(pp["slot"])
        row = table[ids]  # read once, by the fusion that scores it
        shift = take(pp["shift"])[:, None]
        cnt = row[..., 0]
        sm = row[..., 1] - cnt * shift
        total, ssum = take(pp["count"])[:, None], take(pp["seg_sum"])[:, None]
        valid = (cnt >= min_leaf) & (total - cnt >= min_leaf) & take(pp["valid"])[:, None]
        sc = jnp.where(valid, between_ss(cnt, sm, total, ssum), -jnp.inf)
        n_valid = jnp.sum(jnp.isfinite(sc), axis=1, dtype=jnp.int32)
        best = jnp.max(sc, axis=1)
        iota = jnp.arange(v, dtype=jnp.int32)[None, :]
        word = jnp.min(jnp.where(sc == best[:, None], iota, v), axis=1)
        picked = table[ids, jnp.minimum(word, v - 1)]  # [SLOT_BLOCK, 2]
        cnt_w = picked[:, 0]
        sm_w = picked[:, 1] - cnt_w * shift[:, 0]
        out = jnp.stack([best, as_f(word), cnt_w, sm_w, as_f(n_valid)], axis=1)
        return jax.lax.dynamic_update_slice(fields, out, (r0, 0))

    fields = jnp.zeros((rows, 5), jnp.float32)
    fields = jax.lax.fori_loop(0, blocks, score, fields)
    searched, slot = pc["searched"], pc["slot"]
    got = fields[jnp.where(searched & (slot >= 0), pc["rank"], rows - 1)]
    as_i = lambda x: jax.lax.bitcast_convert_type(x, jnp.int32)  # noqa: E731
    bit = (got[:, 0], as_i(got[:, 1]), got[:, 2], got[:, 3], as_i(got[:, 4]))
    init = bit_init(searched.shape[0])
    return tuple(jnp.where(searched, f, i) for f, i in zip(bit, init, strict=True))


@partial(jax.jit, static_argnames=("num_segments", "vocab_size", "slots"), donate_argnums=(7,))
def store_round(y, segment, open_segments, born, sibling, rows, chunks, store: WordStore, tau,
                min_leaf, tie=None, *, num_segments: int, vocab_size: int,
                slots: int):  # fmt: skip
    """One round's BIT candidates of every tree (``[T, ns]`` each, as
    :func:`rljc_jax.splits.bit_search` returns them) and the store updated in place
    (``store`` is donated: the returned one reuses its buffer). Also returns the slots the
    round holds (the most of any tree).

    Args: ``y float32[T, n]`` the growth's targets, ``segment int32[T, n]`` each sample's class,
    ``open_segments bool[T, ns]`` or None, ``born, sibling int32[T, ns]`` (:func:`relations`
    of the last round; all -1 before the first), ``rows int32[T, n, k]`` the samples' word ids
    (ascending, padding last), ``chunks int32[T, n]`` each row's chunks of :data:`ROW_CHUNK`
    ids, ``store`` the last round's store (its ``slot`` all -1 when it holds nothing; the
    buffer from :func:`store_buffer` of ``slots`` slots), which must hold twice the searched
    classes of a tree. ``tie int32[T, ns]``: each class's leaf id, where ``segment`` numbers
    the classes otherwise (a compacted growth, ``forest_fit``; default: the class ids
    themselves); it breaks the size ties of a pair's two children.
    """
    t = segment.shape[0]
    if open_segments is None:
        open_segments = jnp.ones((t, num_segments), bool)
    if tie is None:
        tie = jnp.broadcast_to(jnp.arange(num_segments, dtype=jnp.int32), (t, num_segments))
    plan = partial(_plan_tree, num_segments=num_segments, slots=slots)
    pc, pp, zero, centre, sizes = jax.vmap(plan, in_axes=(0,) * 9 + (None, None))(
        y, segment, open_segments, born, sibling, chunks, store.slot, store.centre, tie, tau,
        min_leaf,
    )  # fmt: skip
    most = jnp.max(sizes, axis=0)  # the loops run the same steps for every tree
    zeroed = partial(_zero_tree, vocab_size=vocab_size)
    hist = jax.vmap(zeroed, in_axes=(0, 0, None))(store.hist, zero, most[0])
    steps = (most[2] + QUERY_BLOCK - 1) // QUERY_BLOCK
    scatter = lambda h, r, c, s, u: _scatter_rows(h, r, c, s, u, vocab_size, steps)  # noqa: E731
    hist = jax.vmap(scatter)(hist, rows, pc["chunk_of"], pc["slots_of"], pc["updates"])
    blocks = (most[1] + SLOT_BLOCK - 1) // SLOT_BLOCK
    score = partial(_score_tree, vocab_size=vocab_size, slots=slots)
    bit = jax.vmap(score, in_axes=(0, 0, 0, None, None))(pc, pp, hist, min_leaf, blocks)
    return bit, WordStore(hist, pc["slot"], centre), most[3]
