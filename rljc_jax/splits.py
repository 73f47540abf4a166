"""Aliasing detection and split selection (paper sections 2.3-2.4, 3.4).

Work is organised by *segments*: a segment is a joint class for RLJC (Eq. 18) and a
(perceptual class, discrete action) pair for RLVC (Eq. 9). For each segment whose Bellman
residuals have a variance above ``tau`` (aliased), every candidate feature of Eq. (19) is scored
by the CART rule: the reduction of the residuals' sum of squared deviations,

    score = n_true * n_false / n * (mean_true - mean_false) ** 2,

(the between-groups sum of squares, computed from counts and sums only: no cancellation of
large sums of squares). Candidates:

- ``BIT`` features: every visual word present in at least one of the segment's percepts; counts
  and sums are scatter-added into ``(segment, word)`` accumulators from the list of present
  ``(sample, word)`` entries (the ``n x k`` id rows, or a sparse list without their padding).
- ``REAL`` / ``ACTION`` thresholds: per component, the samples are sorted by (segment, value);
  segmented prefix sums give every split between consecutive distinct values. The threshold is
  their float32 midpoint, or the upper value when the midpoint rounds onto the lower one, so that
  ``x < threshold`` reproduces exactly the partition that was scored.

Candidates need ``min_leaf_size`` samples on each side. The best one (ties: BIT before REAL
before ACTION, then lower index, then lower threshold) is accepted if a two-sample Student's
t-test (pooled variance) on its two residual sets gives ``p < alpha / m``, ``m`` the number of
candidates the segment had (Bonferroni). When both sides have zero variance (a deterministic
environment) the decision is exact: split iff the means differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._scan import count_cumsum
from ._special import quotients, t_two_sided
from .tree import ACTION, BIT, LEAF, REAL

__all__ = [
    "SplitChoice",
    "segment_stats",
    "choose_splits",
    "chunk_for",
    "fit_chunk",
    "bit_candidates",
    "bit_search",
    "entry_blocks",
    "count_aliased",
    "max_chunk",
    "bit_entries",
    "t_test_pvalue",
    "accept_splits",
    "threshold_columns",
    "segment_orders",
    "refine_orders",
    "aliasing",
    "between_ss",
    "bit_init",
    "bit_pass_chunk",
]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SplitChoice:
    """Per segment (all ``[S]``): the residual statistics and the best candidate split."""

    count: jax.Array  # float32, interactions in the segment
    variance: jax.Array  # float32, population variance of the residuals
    aliased: jax.Array  # bool, variance > tau and count >= 2 * min_leaf_size
    accept: jax.Array  # bool, the best candidate passed the t-test
    kind: jax.Array  # int32, BIT / REAL / ACTION (LEAF when there is no candidate)
    index: jax.Array  # int32, word id or component
    threshold: jax.Array  # float32 (REAL / ACTION)
    score: jax.Array  # float32, reduction of the sum of squared deviations
    p_value: jax.Array  # float32, two-sided t-test
    n_candidates: jax.Array  # int32, m for the Bonferroni correction
    n_true: jax.Array  # float32, samples on the test's true side
    mean_diff: jax.Array  # float32, mean residual on the true side minus the false side
    within_ss: jax.Array  # float32, pooled within-sides sum of squared deviations


def segment_stats(residual, segment, num_segments: int):
    """Counts, means, centred residuals and sums of squared deviations per segment.

    Two scatters of two columns each, ``(1, residual)`` then ``(centred, centred**2)``: the
    same sums as four (each column adds its updates in the same order), in half the kernels.
    """
    ones = jnp.ones_like(residual)
    first = jax.ops.segment_sum(jnp.stack([ones, residual], axis=1), segment, num_segments)
    count = first[:, 0]
    mean = first[:, 1] / jnp.maximum(count, 1.0)
    centred = residual - mean[segment]
    second = jax.ops.segment_sum(
        jnp.stack([centred, centred * centred], axis=1), segment, num_segments
    )
    seg_sum, sse = second[:, 0], second[:, 1]  # seg_sum ~0, kept for exactness
    return count, centred, seg_sum, sse


def between_ss(n_true, sum_true, n, seg_sum):
    n_false = n - n_true
    m_true = sum_true / jnp.maximum(n_true, 1.0)
    m_false = (seg_sum - sum_true) / jnp.maximum(n_false, 1.0)
    return n_true * n_false / jnp.maximum(n, 1.0) * (m_true - m_false) ** 2


def bit_entries(bits):
    """The ``(sample, word)`` entries of ``n x k`` id rows, ``int32[n * k]`` each; padding
    (``-1`` or any id outside the vocabulary) is kept and ignored by :func:`_bit_candidates`."""
    n, k = bits.shape
    sample = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], (n, k)).reshape(-1)
    return sample, bits.reshape(-1)


ENTRY_BLOCK = 1 << 18  # entries per block of a BIT pass's scatter on the CPU (see below)


def entry_blocks(n_entries: int) -> int:
    """The blocks a BIT pass on the CPU splits its ``n_entries`` entries into (about
    ``ENTRY_BLOCK`` each): one scatter per block in a loop keeps each block's indices and
    updates in the caches. The one scatter over 4.8M entries (visual-40k) ran 2.5x slower
    than 20 of 241k entries: its ``float32[E, 2]`` updates (38 MB) went through memory."""
    return max(1, -(-int(n_entries) // ENTRY_BLOCK))


def _accumulate(centred, segment, entry_sample, entry_word, live, size, vocab_size, blocks):
    """``(count, residual sum)`` per ``(segment, word)`` cell, ``float32[size, 2]``: one
    scatter-add of the entries, or ``blocks`` of them in order (the same sums, bit for bit:
    every cell adds its entries in the list's order either way)."""

    # per sample, not per entry: the first cell of its segment's row (past the end if the
    # segment is not searched: every entry of the sample is then dropped) and its update
    # (10 % faster than gathering the segment, its flag and the residual per entry)
    base = jnp.where(live[segment], segment * vocab_size, size)
    upd = jnp.stack([jnp.ones_like(centred), centred], axis=1)

    def add(acc, e_sample, e_word, fresh):
        ok = fresh & (e_word >= 0) & (e_word < vocab_size)
        flat = jnp.where(ok, base[e_sample] + e_word, size)  # out of range: dropped
        return acc.at[flat].add(upd[e_sample], mode="drop")

    acc = jnp.zeros((size, 2), jnp.float32)
    n = entry_sample.shape[0]
    width = -(-n // max(blocks, 1))
    width = min(n, -(-width // 1024) * 1024)  # aligned slices (an odd width ran 1.8x slower)
    blocks = -(-n // max(width, 1))
    if blocks <= 1:
        return add(acc, entry_sample, entry_word, True)

    def block(i, acc):  # the last block ends at n; its entries before i * width are done
        start = jnp.minimum(i * width, n - width)
        fresh = start + jnp.arange(width) >= i * width
        take = lambda x: jax.lax.dynamic_slice(x, (start,), (width,))  # noqa: E731
        return add(acc, take(entry_sample), take(entry_word), fresh)

    return jax.lax.fori_loop(0, blocks, block, acc)


def _bit_candidates(
    centred, segment, entry_sample, entry_word, count, seg_sum, live, num_segments, vocab_size,
    min_leaf, blocks: int = 1,
):  # fmt: skip
    """Best BIT candidate per segment: (score, word, n_true, sum_true, n_valid).

    ``entry_sample[e]`` has word ``entry_word[e]`` (a sparse list of the present features; words
    outside ``[0, vocab_size)`` are padding). Counts and residual sums go into ``(segment,
    word)`` accumulators by scatter (``blocks``: :func:`_accumulate`)."""
    size = num_segments * vocab_size
    acc = _accumulate(centred, segment, entry_sample, entry_word, live, size, vocab_size, blocks)
    cnt = acc[:, 0].reshape(num_segments, vocab_size)
    sm = acc[:, 1].reshape(num_segments, vocab_size)
    total = count[:, None]
    valid = (cnt >= min_leaf) & (total - cnt >= min_leaf) & live[:, None]
    score = jnp.where(valid, between_ss(cnt, sm, total, seg_sum[:, None]), -jnp.inf)
    # the first word of the best score (argmax's rule): two fused reductions, then S gathers
    best = jnp.max(score, axis=1)
    iota = jnp.arange(vocab_size, dtype=jnp.int32)[None, :]
    word = jnp.min(jnp.where(score == best[:, None], iota, vocab_size), axis=1)
    rows = jnp.arange(num_segments)
    n_true, sum_true = cnt[rows, word], sm[rows, word]
    return best, word, n_true, sum_true, valid.sum(axis=1).astype(jnp.int32)


def block_starts(sizes, total: int):
    """``int32[S]``: the first position of each segment's block in an order sorted by segment,
    from the segments' sizes, which sum to ``total`` (static) at most (an exclusive prefix sum
    over the segments: cheaper than a running max over the ``n`` positions, and the same
    integers)."""
    sizes = sizes.astype(jnp.int32)
    return count_cumsum(sizes, total) - sizes


def _segmented_cumsum(values, first):
    """Inclusive prefix sums restarting at each segment's first position ``first[i]``.

    The values are centred per segment (each segment sums to ~0), so the global prefix sum
    stays near zero at segment boundaries and the difference loses no precision to
    earlier segments.
    """
    total = jnp.cumsum(values)
    before = jnp.where(first > 0, total[jnp.maximum(first - 1, 0)], 0.0)
    return total - before


def threshold_columns(real, action, percept_splits: bool, action_splits: bool):
    """The ``(kind, component, values float32[n])`` of every threshold candidate column, in the
    order the split search scores them: REAL components, then ACTION components."""
    columns = []
    if percept_splits and real is not None:
        columns += [(REAL, i, real[:, i]) for i in range(real.shape[1])]
    if action_splits and action is not None:
        columns += [(ACTION, i, action[:, i]) for i in range(action.shape[1])]
    return columns


@jax.jit
def segment_orders(values, segment):
    """``int32[c, n]``: for each column of ``values: float32[n, c]``, the samples sorted by
    (segment, value), ties by sample index: what :func:`choose_splits` needs per column."""
    return jax.vmap(lambda x: jnp.lexsort((x, segment)).astype(jnp.int32), in_axes=1)(values)


@partial(jax.jit, static_argnames=("num_segments",))
def refine_orders(orders, old_segment, new_segment, num_segments: int):
    """:func:`segment_orders` after some segments were split, without sorting: equal to
    ``segment_orders(values, new_segment)``.

    A split sends part of a segment's samples to a new segment; the others keep it. Inside the
    block of one old segment, those that stay and those that move each keep their order (by
    value, ties by sample index); each new segment's block then goes to its place in segment-id
    order (a counting sort: the blocks' starts are the running counts of the segments).
    """
    n = old_segment.shape[0]
    moved = new_segment != old_segment
    pos = jnp.arange(n, dtype=jnp.int32)
    # both segmentations' sizes in one scatter: the new ones in [0, S), the old in [S, 2S)
    both = jnp.concatenate([new_segment, old_segment + num_segments])
    sizes = jax.ops.segment_sum(jnp.ones((2 * n,), jnp.int32), both, 2 * num_segments)
    starts = block_starts(sizes, 2 * n)  # one prefix sum: the old blocks start after n
    start, old_start = starts[:num_segments], starts[num_segments:] - n

    def one(order):
        seg, mv = old_segment[order], moved[order].astype(jnp.int32)
        block = old_start[seg]  # first position of the old block
        mv_upto = count_cumsum(mv)  # moved samples at positions <= i
        mv_before = jnp.where(block > 0, mv_upto[jnp.maximum(block - 1, 0)], 0)
        rank_mv = mv_upto - mv_before - 1  # rank among the old block's movers
        rank_st = pos - block - (mv_upto - mv_before - mv)  # rank among its stayers
        rank = jnp.where(mv > 0, rank_mv, rank_st)
        return jnp.zeros_like(order).at[start[new_segment[order]] + rank].set(order)

    return jax.vmap(one)(orders)


def _threshold_candidates(x, order, centred, segment, count, seg_sum, live, num_segments, min_leaf,
                          cut=None):  # fmt: skip
    """Best ``x < t`` split per segment for one component ``x: float32[n]``, given ``order``,
    the samples sorted by (segment, x) with each segment contiguous (:func:`segment_orders`).

    ``cut``: optional ``float32[num_segments]`` in ``[0, 1)``: random cuts (Extra-Trees'):
    each segment's only candidate is then the partition at ``lo + cut * (hi - lo)``, ``lo``
    and ``hi`` its smallest and largest value of ``x``."""
    n = x.shape[0]
    s_s, x_s, c_s = segment[order], x[order], centred[order]
    pos = jnp.arange(n, dtype=jnp.int32)
    first = block_starts(count, n)[s_s]  # first position of the segment's block
    n_left = (pos - first + 1).astype(jnp.float32)
    sum_left = _segmented_cumsum(c_s, first)
    # the next sample's value and segment (past the end: inf, -1), read in place: a shift by
    # concatenation made four kernels more
    x_next = x_s.at[pos + 1].get(mode="fill", fill_value=jnp.inf)
    s_next = s_s.at[pos + 1].get(mode="fill", fill_value=-1)
    total = count[s_s]
    valid = (
        (s_next == s_s)
        & (x_s < x_next)
        & (n_left >= min_leaf)
        & (total - n_left >= min_leaf)
        & live[s_s]
    )
    if cut is not None:  # the one partition at each segment's random point
        lo = jax.ops.segment_min(x_s, s_s, num_segments)
        hi = jax.ops.segment_max(x_s, s_s, num_segments)
        point = lo + cut * (hi - lo)
        valid = valid & (x_s < point[s_s]) & (x_next >= point[s_s])
    score = jnp.where(valid, between_ss(n_left, sum_left, total, seg_sum[s_s]), -jnp.inf)
    mid = 0.5 * x_s + 0.5 * x_next
    thr = jnp.where(mid > x_s, mid, x_next)  # float32 rounding: keep the scored partition
    best = jax.ops.segment_max(score, s_s, num_segments)
    is_best = valid & (score == best[s_s])
    at = jax.ops.segment_min(jnp.where(is_best, pos, n), s_s, num_segments)
    at = jnp.clip(at, 0, n - 1)
    n_valid = jax.ops.segment_sum(valid.astype(jnp.int32), s_s, num_segments)
    best = jnp.where(n_valid > 0, best, -jnp.inf)
    return best, thr[at], n_left[at], sum_left[at], n_valid


def _compacted_pvalue(has, n_true, n_false, mean_diff, within_ss, size: int):
    """:func:`t_test_pvalue` with ``mask=has`` on the ``has`` segments gathered into ``size``
    slots and scattered back (a ``lax.cond`` takes every segment when more than ``size``
    have a candidate)."""
    total = has.shape[0]

    def compacted(_):
        idx = jnp.nonzero(has, size=size, fill_value=total)[0]
        take = lambda x: x.at[idx].get(mode="fill", fill_value=0)  # noqa: E731
        p = t_test_pvalue(take(n_true), take(n_false), take(mean_diff), take(within_ss),
                          mask=idx < total)  # fmt: skip
        return jnp.ones((total,), jnp.float32).at[idx].set(p, mode="drop")

    def every(_):
        return t_test_pvalue(n_true, n_false, mean_diff, within_ss, mask=has)

    return jax.lax.cond(jnp.sum(has.astype(jnp.int32)) <= size, compacted, every, None)


def t_test_pvalue(n_true, n_false, mean_diff, within_ss, mask=None):
    """Two-sided p-value of Student's two-sample t-test with pooled variance.

    ``within_ss`` is the pooled sum of squared deviations of both groups. Zero within-group
    variance gives p = 0 when the means differ and p = 1 when they do not (no NaN). ``mask``
    (optional bool): the elements to test; the others get p = 1 (and cost no steps of the
    tail's loop).
    """
    df = n_true + n_false - 2.0
    per_df, inv_true, inv_false = quotients(
        (within_ss, jnp.maximum(df, 1.0)), (1.0, jnp.maximum(n_true, 1.0)),
        (1.0, jnp.maximum(n_false, 1.0)),
    )  # fmt: skip
    denom = per_df * (inv_true + inv_false)
    differ = mean_diff != 0
    safe = denom > 0
    t2 = jnp.where(safe, mean_diff**2 / jnp.where(safe, denom, 1.0), 0.0)
    use = safe & (df > 0)  # the others are decided without the tail
    otherwise = jnp.where(df > 0, jnp.where(differ, 0.0, 1.0), 1.0)
    if mask is not None:
        use, otherwise = use & mask, jnp.where(mask, otherwise, 1.0)
    # not jax's betainc: see _special; the tail's loop runs only for ``use``
    return t_two_sided(jnp.maximum(df, 1.0), t2, use, otherwise)


SPLIT_CHUNK = 128  # fewest aliased segments whose BIT candidates are scored per pass
MAX_SPLIT_CHUNK = 4096  # most aliased segments per pass ((segment, word) accumulators)
ACCUMULATOR_BUDGET = 1 << 24  # (segment, word) cells per pass: 128 MiB of float32 pairs


def max_chunk(vocab_size: int) -> int:
    """Aliased segments per BIT pass: at most ``MAX_SPLIT_CHUNK`` and the accumulator budget (a
    power of two, at least ``SPLIT_CHUNK``); the flat ``segment * vocab + word`` index stays in
    int32."""
    cap = MAX_SPLIT_CHUNK
    while cap > SPLIT_CHUNK and (cap + 1) * max(vocab_size, 1) > ACCUMULATOR_BUDGET:
        cap //= 2
    if (cap + 1) * max(vocab_size, 1) >= 2**31:
        raise ValueError(f"vocabulary of {vocab_size} words is too large for the split search")
    return cap


def chunk_for(n_aliased: int, vocab_size: int, num_segments: int) -> int:
    """The static pass size for ``n_aliased`` aliased segments: a power of two from
    ``SPLIT_CHUNK`` (few compilations per fit), within :func:`max_chunk` and ``num_segments``."""
    want = max(SPLIT_CHUNK, 1 << (max(int(n_aliased), 1) - 1).bit_length())
    return max(1, min(want, max_chunk(vocab_size), num_segments))


def fit_chunk(vocab_size: int, num_segments: int) -> int:
    """The one BIT pass size of a fit's split search (one compiled pass per fit): an eighth of
    the segments as a power of two (about the aliased segments of a late iteration: a third
    to a half of the classes on the benchmark datasets), from ``SPLIT_CHUNK``, within
    :func:`max_chunk` and the number of segments. More aliased segments than that take more
    passes of the same program."""
    return chunk_for(num_segments // 8, vocab_size, num_segments)


def bit_init(num_segments: int):
    """BIT candidates of no segment: ``(score, word, n_true, sum_true, n_valid)``."""
    return (
        jnp.full((num_segments,), -jnp.inf, jnp.float32),
        jnp.zeros((num_segments,), jnp.int32),
        jnp.zeros((num_segments,), jnp.float32),
        jnp.zeros((num_segments,), jnp.float32),
        jnp.zeros((num_segments,), jnp.int32),
    )


_bit_init_jit = jax.jit(bit_init, static_argnums=0)


def _ranks(aliased):
    """``int32[S]``: each aliased segment's rank among the aliased segments, in id order."""
    return count_cumsum(aliased.astype(jnp.int32)) - 1


def _bit_slots(centred, segment, entries, count, seg_sum, aliased, rank, vocab_size, min_leaf,
               chunk, start, blocks: int = 1):  # fmt: skip
    """BIT candidates of the aliased segments of rank ``[start, start + chunk)`` (``rank``:
    :func:`_ranks`): ``(seg_ids int32[chunk], out)``, ``out`` the candidates' five fields
    (:func:`_bit_candidates`) of each slot, slot ``j`` the segment ``seg_ids[j]`` of rank
    ``start + j`` (``num_segments`` past the last one).

    The aliased segments are ranked in id order; those of the pass are packed into slots
    ``0..chunk-1`` (every other sample goes to the ignored slot ``chunk``), so the ``(slot,
    word)`` accumulators cost ``O(chunk * vocabulary)`` whatever the number of segments.
    """
    e_sample, e_word = entries
    num_segments = count.shape[0]
    # ids[j]: the segment of rank j (num_segments past the last one), padded for the last pass
    ids = jnp.full((num_segments + chunk,), num_segments, jnp.int32)
    ids = ids.at[jnp.where(aliased, rank, num_segments + chunk)].set(
        jnp.arange(num_segments, dtype=jnp.int32), mode="drop"
    )
    seg_ids = jax.lax.dynamic_slice(ids, (start,), (chunk,))  # [chunk]
    # each segment's slot, elementwise (a scatter of the slots into a filled array compiled two
    # kernels more): its rank within the pass, or the ignored slot
    in_pass = aliased & (rank >= start) & (rank < start + chunk)
    slot = jnp.where(in_pass, rank - start, chunk)
    slot_ids = jnp.concatenate([seg_ids, jnp.full((1,), num_segments, jnp.int32)])
    pad = lambda x, v: jnp.concatenate([x, jnp.full((1,), v, x.dtype)])  # noqa: E731
    out = _bit_candidates(
        centred, slot[segment], e_sample, e_word, pad(count, 0.0)[slot_ids],
        pad(seg_sum, 0.0)[slot_ids], pad(aliased, False)[slot_ids], chunk + 1, vocab_size,
        min_leaf, blocks,
    )  # fmt: skip
    return seg_ids, tuple(o[:chunk] for o in out)


def _bit_pass(centred, segment, entries, count, seg_sum, aliased, vocab_size, min_leaf, chunk,
              start, acc, blocks: int = 1):  # fmt: skip
    """BIT candidates of the aliased segments of rank ``[start, start + chunk)``, into ``acc``
    (:func:`_bit_slots`)."""
    rank = _ranks(aliased)
    seg_ids, out = _bit_slots(centred, segment, entries, count, seg_sum, aliased, rank,
                              vocab_size, min_leaf, chunk, start, blocks)  # fmt: skip
    return tuple(a.at[seg_ids].set(o, mode="drop") for a, o in zip(acc, out, strict=True))


def aliasing(residual, segment, num_segments, tau, min_leaf, open_segments=None):
    """Segment statistics and the aliasing test (variance above tau, room for two sides);
    ``open_segments bool[num_segments]``, if given, also restricts it to the open ones."""
    count, centred, seg_sum, sse = segment_stats(residual, segment, num_segments)
    variance = sse / jnp.maximum(count, 1.0)
    aliased = (variance > tau) & (count >= 2.0 * min_leaf)
    if open_segments is not None:
        aliased = aliased & open_segments
    return count, centred, seg_sum, sse, variance, aliased


def count_aliased(residual, segment, num_segments: int, tau, min_leaf_size, open_segments=None):
    """The number of aliased (and open, if ``open_segments`` is given) segments (traceable):
    it sizes the BIT passes of the search."""
    min_leaf = jnp.asarray(min_leaf_size, jnp.float32)
    return jnp.sum(aliasing(residual, segment, num_segments, tau, min_leaf, open_segments)[-1])


@partial(jax.jit, static_argnames=("num_segments", "vocab_size", "chunk", "blocks"))
def bit_pass_chunk(residual, segment, entries, tau, min_leaf_size, start, acc, open_segments=None,
                  *, num_segments: int, vocab_size: int, chunk: int, blocks: int = 1):  # fmt: skip
    min_leaf = jnp.asarray(min_leaf_size, jnp.float32)
    count, centred, seg_sum, _, _, aliased = aliasing(
        residual, segment, num_segments, tau, min_leaf, open_segments
    )
    acc = bit_init(num_segments) if acc is None else acc
    return _bit_pass(centred, segment, entries, count, seg_sum, aliased, vocab_size, min_leaf,
                     chunk, start, acc, blocks)  # fmt: skip


def bit_candidates(
    residual, segment, entries, *, num_segments: int, vocab_size: int, tau, min_leaf_size,
    n_aliased: int, chunk: int,
):  # fmt: skip
    """The BIT candidates of every aliased segment, ``chunk`` of them per jitted pass (on the
    device, nothing read back), for :func:`choose_splits`'s ``bit`` argument.

    ``entries`` is ``(entry_sample int32[E], entry_word int32[E])`` (:func:`bit_entries`);
    ``n_aliased`` (from the caller's residual statistics) sets the number of passes. Each pass
    is compiled once per ``chunk``; the rest of the split search once per fit.
    """
    # the first pass starts from no candidate; given as an array (not None), so that every
    # pass is one signature: one compiled program
    acc = _bit_init_jit(num_segments)
    for start in range(0, max(int(n_aliased), 1), chunk):
        acc = bit_pass_chunk(
            residual, segment, entries, tau, min_leaf_size, np.int32(start), acc,
            num_segments=num_segments, vocab_size=vocab_size, chunk=chunk,
        )  # fmt: skip
    return acc


def bit_search(residual, segment, entries, *, num_segments: int, vocab_size: int, tau,
               min_leaf_size, chunk: int, open_segments=None, blocks: int = 1):  # fmt: skip
    """:func:`bit_candidates` as one traceable program: the passes (``chunk`` aliased segments
    each) run in a ``lax.while_loop`` whose trip count the device computes, so the host needs
    no count of the aliased segments. Equal to :func:`bit_candidates` (no pass when no segment
    is aliased: the first pass of :func:`bit_candidates` then changes nothing). ``blocks``:
    the scatter of a pass in that many blocks (:func:`entry_blocks`; the same result)."""
    min_leaf = jnp.asarray(min_leaf_size, jnp.float32)
    count, centred, seg_sum, _, _, aliased = aliasing(
        residual, segment, num_segments, tau, min_leaf, open_segments
    )
    n_aliased = jnp.sum(aliased.astype(jnp.int32))
    rank = _ranks(aliased)

    # each pass writes its slots' candidates to the rows of their ranks, one float32[chunk, 5]
    # block (the integer fields' bits as float32), then every aliased segment reads the row of
    # its rank: two kernels where a scatter per field made ten
    bits_of = lambda x: jax.lax.bitcast_convert_type(x, jnp.float32)  # noqa: E731

    def body(state):
        start, rows = state
        _, out = _bit_slots(centred, segment, entries, count, seg_sum, aliased, rank,
                            vocab_size, min_leaf, chunk, start, blocks)  # fmt: skip
        s, w, nt, st, nv = out
        block = jnp.stack([s, bits_of(w), nt, st, bits_of(nv)], axis=1)
        return start + chunk, jax.lax.dynamic_update_slice(rows, block, (start, 0))

    start = jnp.zeros((), jnp.int32)
    rows = jnp.zeros((num_segments + chunk, 5), jnp.float32)
    rows = jax.lax.while_loop(lambda s: s[0] < n_aliased, body, (start, rows))[1]
    got = rows[jnp.maximum(rank, 0)]  # [S, 5]
    int_of = lambda x: jax.lax.bitcast_convert_type(x, jnp.int32)  # noqa: E731
    fields = (got[:, 0], int_of(got[:, 1]), got[:, 2], got[:, 3], int_of(got[:, 4]))
    return tuple(
        jnp.where(aliased, f, i) for f, i in zip(fields, bit_init(num_segments), strict=True)
    )


@partial(
    jax.jit,
    static_argnames=(
        "num_segments",
        "vocab_size",
        "percept_splits",
        "action_splits",
        "bonferroni",
        "test_size",
    ),
)
def choose_splits(
    residual,
    segment,
    bits,
    real,
    action,
    *,
    num_segments: int,
    vocab_size: int,
    tau,
    alpha,
    min_leaf_size,
    percept_splits: bool = True,
    action_splits: bool = True,
    bonferroni: bool = True,
    entries=None,
    bit=None,
    orders=None,
    action_alpha=None,
    cuts=None,
    open_segments=None,
    test_size: int | None = None,
) -> SplitChoice:
    """The split search of one outer iteration, residuals to chosen splits (Eq. 19, s. 3.4).

    Scores every candidate feature of every aliased segment, keeps the best one per segment and
    runs the (Bonferroni-corrected) t-test on it: one jitted call, nothing leaves the device.

    Args:
      residual: float32[n] Bellman residuals (Eqs. 8, 17).
      segment: int32[n] segment of each interaction, in ``[0, num_segments)``.
      bits: int32[n, k] word ids (-1 padding, no duplicates in a row) or None.
      real: float32[n, d] or None. action: float32[n, a] or None (RLVC).
      entries: optional ``(entry_sample int32[E], entry_word int32[E])``, the present words as
        a sparse list (what :func:`bit_entries` makes of ``bits``, without the padding); given,
        it replaces ``bits`` for the scoring (``bits`` then only says that words exist).
      bit: optional BIT candidates from :func:`bit_candidates` (scored a chunk of aliased
        segments per pass); default: scored here in one pass over every segment. The result
        does not depend on it.
      orders: optional ``int32[c, n]``, per threshold column (:func:`threshold_columns`) the
        samples sorted by (segment, value) (:func:`segment_orders`, kept up to date by
        :func:`refine_orders`); default: sorted here.
      action_alpha: optional level of the stricter gate of action tests (``RLJCConfig``):
        an accepted action test also needs ``p < action_alpha / m``; a segment whose best
        test is an action test that fails it takes its best percept test instead, under
        ``alpha``'s gate (``m`` unchanged).
      cuts: optional ``float32[num_segments, c]`` in ``[0, 1)``, per segment and threshold
        column: random cuts (Extra-Trees' randomization, Geurts et al. 2006): each column's
        only candidate is the partition at the segment's ``lo + cut * (hi - lo)``; the best
        column among those still faces the t-test gate. Default: every partition.
      open_segments: optional ``bool[num_segments]``: only these segments are searched (the
        others are treated as not aliased). A growth on fixed targets gives the segments that
        its last round left unchanged their last round's answer again, so it searches only
        the new ones (``forest_fit``); ``bit`` must then be scored with the same mask.
      test_size: optional static bound of the segments with a candidate (e.g. the aliased
        count, as a power of two): the t-test's tail (three ``lgamma`` and a continued
        fraction per segment) then runs on that many compacted segments instead of all
        ``num_segments`` (:func:`accept_splits`); the same p-values.
    """
    min_leaf = jnp.asarray(min_leaf_size, jnp.float32)
    count, centred, seg_sum, sse, variance, aliased = aliasing(
        residual, segment, num_segments, tau, min_leaf, open_segments
    )
    stats = (centred, segment, count, seg_sum, aliased, min_leaf)
    candidates: list[_Column] = []
    n_cand = jnp.zeros((num_segments,), jnp.int32)
    if percept_splits and bits is not None and bits.shape[1] and vocab_size > 0:
        column, n_valid = _word_column(bits, entries, bit, stats, vocab_size, num_segments)
        candidates.append(column)
        n_cand = n_cand + n_valid
    columns = threshold_columns(real, action, percept_splits, action_splits)
    if columns:
        found, n_valid = _threshold_candidates_of(columns, orders, cuts, stats, num_segments)
        candidates += found
        n_cand = n_cand + n_valid
    if not candidates:  # nothing can be split
        candidates = [_no_candidate(num_segments)]

    gate = (count, seg_sum, sse, aliased, n_cand, alpha, bonferroni, test_size)
    best = _decide(candidates, *gate)  # ties: BIT, then REAL, then ACTION; lower index
    if action_alpha is not None:
        # an action test must also pass the stricter gate; where it does not, the segment's
        # best percept test (if any) is taken instead, under the percept gate
        passes = best["p_value"] < action_alpha / jnp.maximum(n_cand, 1).astype(jnp.float32)
        failed = (best["kind"] == ACTION) & ~passes
        no_action = [c._replace(score=jnp.where(c.kind == ACTION, -jnp.inf, c.score))
                     for c in candidates]  # fmt: skip
        percept = _decide(no_action, *gate)  # no percept candidate: LEAF, not accepted
        best = {f: jnp.where(failed, percept[f], v) for f, v in best.items()}
    return SplitChoice(count=count, variance=variance, aliased=aliased, n_candidates=n_cand, **best)


class _Column(NamedTuple):
    """One candidate column's best split per segment (all ``[S]``)."""

    score: jax.Array  # float32: the between-sides sum of squares (Eq. 19's reduction)
    kind: jax.Array  # int32: BIT, REAL or ACTION
    feature: jax.Array  # int32: the word or component tested
    threshold: jax.Array  # float32 (0 for a word)
    n_true: jax.Array  # float32: samples on the test's true side
    sum_true: jax.Array  # float32: their residuals' sum


def _word_column(bits, entries, bit, stats, vocab_size: int, num_segments: int):
    """The visual words' candidates (``bit``, or one BIT pass over every segment here) and
    how many valid words each segment has."""
    centred, segment, count, seg_sum, aliased, min_leaf = stats
    if bit is None:  # one pass over every segment
        entries = bit_entries(bits) if entries is None else entries
        bit = _bit_pass(
            centred, segment, entries, count, seg_sum, aliased, vocab_size, min_leaf,
            num_segments, jnp.int32(0), bit_init(num_segments),
        )  # fmt: skip
    s, w, nt, st, nv = bit
    return _Column(s, jnp.full_like(w, BIT), w, jnp.zeros_like(s), nt, st), nv


def _threshold_candidates_of(columns, orders, cuts, stats, num_segments: int):
    """Every threshold column's candidates (every segment at once: no per-segment state) and
    how many valid partitions each segment has."""
    centred, segment, count, seg_sum, aliased, min_leaf = stats
    if cuts is not None and cuts.shape != (num_segments, len(columns)):
        raise ValueError(f"choose_splits: cuts must have shape {(num_segments, len(columns))} "
                         f"(segments, threshold columns), got {cuts.shape}")  # fmt: skip
    xs = jnp.stack([c for _, _, c in columns], axis=1)  # float32[n, c]
    if orders is None:
        orders = segment_orders(xs, segment)
    s, t, nt, st, nv = jax.vmap(
        _threshold_candidates,
        in_axes=(1, 0, None, None, None, None, None, None, None, None if cuts is None else 1),
        out_axes=1,
    )(xs, orders, centred, segment, count, seg_sum, aliased, num_segments, min_leaf, cuts)
    found = [
        _Column(s[:, j], jnp.full((num_segments,), kind, jnp.int32),
                jnp.full((num_segments,), i, jnp.int32), t[:, j], nt[:, j], st[:, j])
        for j, (kind, i, _) in enumerate(columns)
    ]  # fmt: skip
    return found, nv.sum(axis=1)


def _no_candidate(num_segments: int) -> _Column:
    zero_f = jnp.zeros((num_segments,), jnp.float32)
    zero_i = jnp.zeros((num_segments,), jnp.int32)
    return _Column(jnp.full_like(zero_f, -jnp.inf), zero_i, zero_i, zero_f, zero_f, zero_f)


def _decide(candidates: list[_Column], count, seg_sum, sse, aliased, n_cand, alpha,
            bonferroni: bool, test_size: int | None) -> dict:  # fmt: skip
    """The best candidate per segment, its statistics and its gate."""
    # argmax's rule (the first of the best columns) as a running select over the few
    # columns: elementwise, where a stack and a gather per field made a kernel each
    score, pick = candidates[0].score, jnp.zeros(candidates[0].score.shape, jnp.int32)
    for j, c in enumerate(candidates[1:], 1):
        better = c.score > score
        score, pick = jnp.where(better, c.score, score), jnp.where(better, j, pick)

    def take(field: str):
        out = getattr(candidates[0], field)
        for j, c in enumerate(candidates[1:], 1):
            out = jnp.where(pick == j, getattr(c, field), out)
        return out

    has = (score > 0) & aliased
    n_true, sum_true = take("n_true"), take("sum_true")
    n_false = count - n_true
    mean_true, mean_false = quotients(
        (sum_true, jnp.maximum(n_true, 1.0)), (seg_sum - sum_true, jnp.maximum(n_false, 1.0))
    )
    mean_diff = mean_true - mean_false
    within = jnp.maximum(sse - score, 0.0)
    p, accept = accept_splits(has, n_true, n_false, mean_diff, within, n_cand, alpha,
                              bonferroni, test_size)  # fmt: skip
    return {"accept": accept, "kind": jnp.where(has, take("kind"), LEAF),
            "index": take("feature"), "threshold": take("threshold"),
            "score": jnp.where(has, score, 0.0), "p_value": p, "n_true": n_true,
            "mean_diff": mean_diff, "within_ss": within}  # fmt: skip


def accept_splits(
    has, n_true, n_false, mean_diff, within_ss, n_candidates, alpha, bonferroni: bool = True,
    test_size: int | None = None,
):  # fmt: skip
    """The t-test gate: ``(p_value, accept)`` per segment, Bonferroni-corrected.

    ``test_size`` (static): the p-values of the ``has`` segments are computed on them alone,
    gathered into that many slots (the others' p is 1, as the mask gives them), unless more
    segments than that have a candidate (then on all of them, as without it): the same
    values in a fraction of the work when few of many segments can split."""
    if test_size is None or test_size >= has.shape[0]:
        p = t_test_pvalue(n_true, n_false, mean_diff, within_ss, mask=has)
    else:
        p = _compacted_pvalue(has, n_true, n_false, mean_diff, within_ss, test_size)
    level = alpha / jnp.maximum(n_candidates, 1).astype(jnp.float32) if bonferroni else alpha
    return p, has & (p < level)
