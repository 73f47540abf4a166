"""Visual words in the forms the kernels read: canonical id rows and word bitmaps.

A percept's visual words arrive as id rows ``int32[n, k]`` in any order with ``-1`` padding
(:class:`rljc_jax.Percepts`). The walks over a tree read them in one of two forms:

- canonical rows (:func:`canonical_bits`): ascending, the padding last as :data:`PAD_KEY`, so a
  word test is a binary search over the row;
- word bitmaps (:func:`word_bitmap`): ``uint32[n, ceil(V / 32)]``, bit ``w % 32`` of word
  ``w // 32`` set when word ``w`` is present, so a word test is one load and a shift.

The host twins (``*_host``) prepare a fit's database without compiling a program.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "PAD_KEY",
    "canonical_bits",
    "canonical_bits_host",
    "word_bitmap",
    "word_bitmap_host",
    "present_ids",
    "bitmap_rows",
    "word_rows",
]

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


def word_rows(bits):
    """The walks' form of ``bits``: a :func:`word_bitmap` as it is, id rows made canonical."""
    if bits is None or bits.dtype == jnp.uint32:
        return bits
    return canonical_bits(bits)
