"""The fast sensor: maze position -> square window of the tapestry -> visual feature ids (jitted).

Coordinates (shared with the maze): a position ``(x, y)`` in ``[0, 1]^2``, ``y`` up, looks at the
tapestry pixel ``col = x * 1280``, ``row = (1 - y) * 1280``. The window of side ``W`` pixels covers
the integer pixel columns ``[c0, c0 + W)`` and rows ``[r0, r0 + W)`` with
``c0 = floor(col - W / 2 + 1/2)`` (:func:`window_origin`). A keypoint at OpenCV point ``(kx, ky)``
lies in pixel ``(floor(ky + 1/2), floor(kx + 1/2))``, so it is inside the window iff that pixel is.
Pixels outside the tapestry are black: they hold no keypoint.

A percept's bits are the ids of the visual features carried by the keypoints inside the window:
``bits: int32[m, K]`` sorted ascending, unique, ``-1`` = padding, ``K`` static. By default ``K`` is
an upper bound on the number of (keypoint, id) pairs any window can hold (an exact box count over
every integer window origin), so no percept can overflow.

Speed: the (keypoint, id) pairs are bucketed in a grid of ``cell`` x ``cell`` pixel cells,
each padded to the fullest cell's count; a window meets at most ``(W - 1) // cell + 2`` cells per
axis, so each position tests only those candidates, compacts the ones inside into ``K`` slots,
sorts them and keeps the first occurrence of each id.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from rljc_jax.types import Percepts

from .sift import Vocabulary

__all__ = ["DEFAULT_WINDOW", "make_sensor", "window_origin", "max_pairs_in_window", "crop_window"]

_BATCH = 1024  # positions vmapped at once inside sense
DEFAULT_WINDOW = 192
"""Window side in pixels. Tiles are 128 px and objects leave black margins of 14..60 px, so the
largest blank stretch between two objects is about 120 px (less where a shared motif's plate
overhangs a silhouette); a 192 px window (1.5 tiles, 3 maze
steps of 64 px) always overlaps at least one object (the minimum over the tapestry is reported in
docs/vision.md), and windows one step apart share two thirds of their area."""


def window_origin(positions, window: int, size: int = 1280):
    """``float32[m, 2]`` maze positions -> ``int32[m, 2]`` window origin ``(c0, r0)`` in pixels."""
    positions = jnp.asarray(positions, jnp.float32)
    col = positions[..., 0] * size
    row = (1.0 - positions[..., 1]) * size
    half = window / 2.0 - 0.5
    return jnp.stack([jnp.floor(col - half), jnp.floor(row - half)], -1).astype(jnp.int32)


def _pairs(vocab: Vocabulary) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (keypoint, id) pairs: pixel column, pixel row and id, ``int32[q]`` each."""
    ids = vocab.keypoint_ids
    p, j = np.nonzero(ids >= 0)
    pix = np.floor(vocab.keypoint_xy + 0.5).astype(np.int32)
    return pix[p, 0], pix[p, 1], ids[p, j].astype(np.int32)


def max_pairs_in_window(vocab: Vocabulary, window: int) -> int:
    """Largest number of (keypoint, id) pairs in any ``window`` x ``window`` window (box sums)."""
    rows, cols = vocab.image_shape
    u, v, _ = _pairs(vocab)
    hist = np.zeros((rows + 2 * window, cols + 2 * window), np.int64)
    np.add.at(hist, (v + window, u + window), 1)
    integral = np.pad(hist.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    box = (
        integral[window:, window:]
        - integral[:-window, window:]
        - integral[window:, :-window]
        + integral[:-window, :-window]
    )
    return int(box.max())


def _cell_tables(vocab: Vocabulary, cell: int):
    """Pairs bucketed by cell: ``int32[G*G, C]`` columns, rows and ids (padding id = -1)."""
    rows, cols = vocab.image_shape
    gr, gc = -(-rows // cell), -(-cols // cell)
    u, v, ids = _pairs(vocab)
    cell_of = (v // cell) * gc + (u // cell)
    order = np.argsort(cell_of, kind="stable")
    u, v, ids, cell_of = u[order], v[order], ids[order], cell_of[order]
    counts = np.bincount(cell_of, minlength=gr * gc)
    cap = max(int(counts.max(initial=0)), 1)
    slot = np.arange(cell_of.size) - np.concatenate([[0], np.cumsum(counts)[:-1]])[cell_of]
    tu = np.full((gr * gc, cap), -(10**6), np.int32)  # far outside every window
    tv = np.full((gr * gc, cap), -(10**6), np.int32)
    tid = np.full((gr * gc, cap), -1, np.int32)
    tu[cell_of, slot], tv[cell_of, slot], tid[cell_of, slot] = u, v, ids
    return tu, tv, tid, (gr, gc)


def make_sensor(
    vocab: Vocabulary, window: int = DEFAULT_WINDOW, k_max: int | None = None, cell: int = 64
):
    """Build ``sense(positions: float32[m, 2]) -> Percepts(bits=int32[m, K])``, jitted.

    Args:
        vocab: the visual vocabulary (its keypoint tables are closed over as constants).
        window: window side in pixels.
        k_max: the static width ``K``; None = :func:`max_pairs_in_window` rounded up to a multiple
            of 8, which no percept can exceed. A smaller value raises unless it is still at least
            that bound (use ``sense.count`` to measure real id counts first).
        cell: grid cell side in pixels (speed only; results do not depend on it).

    Returns:
        ``sense``, a pure jitted function of positions; ``sense.single(position: float32[2])``
        gives one row ``int32[K]``, ``sense.count(positions) -> int32[m]`` the id counts, and
        ``sense.k_max`` / ``sense.window`` the static parameters, ``sense.words(positions)``
        the same percepts as word bitmaps ``uint32[m, ceil(V / 32)]`` (faster; what a closed
        loop feeds the models). ``sense`` composes with ``jit``, ``vmap`` and ``lax.scan``.
    """
    window, cell = int(window), int(cell)
    if window < 1 or cell < 1:
        raise ValueError(f"make_sensor: window and cell must be >= 1, got {window}, {cell}")
    bound = max_pairs_in_window(vocab, window)
    k = 8 * max(1, math.ceil(bound / 8)) if k_max is None else int(k_max)
    if k < bound:
        raise ValueError(
            f"make_sensor: k_max={k} could overflow: a {window} px window can hold up to {bound} "
            "(keypoint, id) pairs; pass k_max=None"
        )
    tu, tv, tid, (gr, gc) = _cell_tables(vocab, cell)
    n_axis = (window - 1) // cell + 2
    size = vocab.image_shape[1]
    if vocab.image_shape[0] != size:
        raise ValueError(f"make_sensor: the tapestry must be square, got {vocab.image_shape}")
    tu, tv, tid = jnp.asarray(tu), jnp.asarray(tv), jnp.asarray(tid)
    big = jnp.int32(np.iinfo(np.int32).max)
    offsets = jnp.arange(n_axis, dtype=jnp.int32)

    def _candidates(position):
        """Ids of the pairs in the cells the window meets, and which are inside, ``[L]`` each."""
        c0, r0 = window_origin(position[None], window, size)[0]
        ci = c0 // cell + offsets  # cells met by the window, per axis
        ri = r0 // cell + offsets
        ok = ((ci >= 0) & (ci < gc))[None, :] & ((ri >= 0) & (ri < gr))[:, None]
        flat = jnp.clip(ri, 0, gr - 1)[:, None] * gc + jnp.clip(ci, 0, gc - 1)[None, :]
        flat = jnp.where(ok, flat, 0).reshape(-1)
        u, v, ids = tu[flat].reshape(-1), tv[flat].reshape(-1), tid[flat].reshape(-1)
        valid = jnp.repeat(ok.reshape(-1), tu.shape[1], total_repeat_length=u.shape[0])
        inside = valid & (ids >= 0) & (u >= c0) & (u < c0 + window) & (v >= r0) & (v < r0 + window)
        return ids, inside

    def _sorted_ids(position):
        """``int32[K]`` ids of the pairs inside, sorted (``big`` = none), and first occurrences."""
        ids, inside = _candidates(position)
        # Compact the (at most K) pairs inside into K slots, then sort K values, not L.
        slot = jnp.where(inside, jnp.cumsum(inside) - 1, k)
        s = jnp.sort(jnp.full(k, big, jnp.int32).at[slot].set(ids, mode="drop"))
        first = (s != big) & jnp.concatenate([jnp.ones(1, bool), s[1:] != s[:-1]])
        return s, first

    def single(position):
        s, first = _sorted_ids(position)
        dest = jnp.where(first, jnp.cumsum(first) - 1, k)
        return jnp.full(k, -1, jnp.int32).at[dest].set(s, mode="drop")

    def count_single(position):
        return jnp.sum(_sorted_ids(position)[1], dtype=jnp.int32)

    n_words = max(1, -(-int(vocab.size) // 32))
    shifts = jnp.left_shift(jnp.uint32(1), jnp.arange(32, dtype=jnp.uint32))

    def words_single(position):
        """The row's ids as one bitmap ``uint32[n_words]``: no compaction, no sort (a present
        id is one flag of a dense row, repeats merge), then 32 flags to a word."""
        ids, inside = _candidates(position)
        slot = jnp.where(inside, ids, 32 * n_words)
        dense = jnp.zeros(32 * n_words, bool).at[slot].set(True, mode="drop")
        return jnp.sum(jnp.where(dense.reshape(n_words, 32), shifts, jnp.uint32(0)), axis=1,
                       dtype=jnp.uint32)  # fmt: skip

    @jax.jit
    def _sense(positions) -> Percepts:
        # vmap over chunks of positions (keeps the [chunk, L] temporaries in cache).
        return Percepts(bits=jax.lax.map(single, positions, batch_size=_BATCH))

    @jax.jit
    def _words(positions):
        return jax.lax.map(words_single, positions, batch_size=_BATCH)

    def _positions(positions):
        if jnp.ndim(positions) == 1:
            positions = jnp.reshape(positions, (1, -1))
        if jnp.ndim(positions) != 2 or jnp.shape(positions)[-1] != 2:
            raise ValueError(f"sense: positions must have shape (m, 2), got {jnp.shape(positions)}")
        return jnp.asarray(positions, jnp.float32)

    def sense(positions) -> Percepts:
        """``positions float32[m, 2]`` (or ``[2]``) -> ``Percepts(bits=int32[m, K])``."""
        return _sense(_positions(positions))

    def words(positions):
        """``positions float32[m, 2]`` (or ``[2]``) -> the same percepts as a word bitmap
        ``uint32[m, ceil(V / 32)]`` over the vocabulary's ``V`` ids: ``words.word_bitmap`` of
        ``sense(positions).bits``, 2.1-2.5x faster (no sort). The learnt models' queries take it in
        place of the id rows (a closed loop never needs the rows)."""
        return _words(_positions(positions))

    # the sensor's other forms, as attributes of the function (a function has no declared
    # attributes for the type checker)
    sense._cache_size = _sense._cache_size  # type: ignore[attr-defined]
    sense.single = jax.jit(single)  # type: ignore[attr-defined]
    sense.count = jax.jit(jax.vmap(count_single))  # type: ignore[attr-defined]
    sense.words = words  # type: ignore[attr-defined]
    sense.k_max = k  # type: ignore[attr-defined]
    sense.window = window  # type: ignore[attr-defined]
    return sense


def crop_window(tapestry: np.ndarray, positions, window: int = DEFAULT_WINDOW) -> list[np.ndarray]:
    """The window images the sensor looks at, black outside the tapestry (for the real path).

    Returns:
        ``m`` arrays ``uint8[window, window, 3]``.
    """
    tapestry = np.asarray(tapestry)
    size = tapestry.shape[1]
    origins = np.asarray(window_origin(positions, window, size)).reshape(-1, 2)
    padded = np.pad(tapestry, ((window, window), (window, window), (0, 0)))
    o = np.clip(origins, -window, size) + window
    return [padded[r : r + window, c : c + window].copy() for c, r in o]
