"""Shared host-side preparation of databases and queries (validation, canonical arrays)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .types import Percepts, Transitions, validate_percepts, validate_transitions
from .words import PAD_KEY, canonical_bits_host, present_ids, word_bitmap_host


def unique_rows(bits: np.ndarray | None) -> np.ndarray | None:
    """Canonical rows with each id once: ascending, repeats and padding (-1) last as
    ``PAD_KEY`` (``words.canonical_bits_host`` of the rows without their repeats, a word is
    present or not). Rows already so (:func:`_canonical_already`) only take ``PAD_KEY``;
    others one sort, and their repeats are packed out by their running counts."""
    if bits is None:
        return None
    if bits.shape[1] >= 2 and _canonical_already(bits):
        return np.where(bits < 0, PAD_KEY, bits).astype(np.int32, copy=False)  # no sort
    s = canonical_bits_host(bits)
    if s.shape[1] < 2:
        return s
    repeat = np.zeros(s.shape, bool)
    repeat[:, 1:] = (s[:, 1:] == s[:, :-1]) & (s[:, 1:] < PAD_KEY)
    if not repeat.any():
        return s
    keep = ~repeat
    out = np.full_like(s, PAD_KEY)
    row, col = np.nonzero(keep)
    out[row, (np.cumsum(keep, axis=1) - 1)[row, col]] = s[row, col]
    return out


def _canonical_already(bits: np.ndarray) -> bool:
    """Whether id rows already ascend strictly (each id once) with their padding (negative)
    last: the maze's sensor writes them so, and a check is a third of the sort's time."""
    u = np.asarray(bits, np.int32).view(np.uint32)  # -1 -> the largest: ids ascend to it
    left, right = u[:, :-1], u[:, 1:]
    return bool(np.all((right > left) | (right == np.uint32(0xFFFFFFFF))))


def _trim(bits: np.ndarray | None) -> np.ndarray | None:
    """Drop the all-padding columns at the end of canonical rows (every kernel costs O(k))."""
    if bits is None:
        return None
    width = max(1, int((bits < PAD_KEY).sum(axis=1).max()))
    return np.ascontiguousarray(bits[:, :width])


ENTRY_STEPS = 16  # entry lists are padded to a multiple of n * k / ENTRY_STEPS


def _entries(bits: np.ndarray, multiple: int = 1):
    """The present ``(sample, word)`` pairs of canonical rows, padded (word -1) to a multiple of
    ``n * k / ENTRY_STEPS``: the length then depends on the shape (and the fill), not on the
    exact count, so a
    fit on other data of the same shape compiles nothing new. The length is rounded up to a
    ``multiple`` (the device count of a sharded database)."""
    present, ids = present_ids(bits)
    dense = max(bits.size, 1)
    cap = -(-dense * int(np.ceil(ENTRY_STEPS * max(present.size, 1) / dense)) // ENTRY_STEPS)
    cap = -(-cap // multiple) * multiple
    sample, word = np.zeros(cap, np.int32), np.full(cap, -1, np.int32)
    sample[: present.size], word[: ids.size] = present, ids
    return jax.device_put((sample, word))


def _place_entries(bits: np.ndarray, given):
    """Entry lists on the device; split over the devices of ``given`` when the database's bits
    came sharded, so the word scatter of the split search runs partitioned too."""
    devices = given.sharding.device_set if isinstance(given, jax.Array) else set()
    if len(devices) <= 1:
        return _entries(bits)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    ordered = sorted(devices, key=lambda d: d.id)  # type: ignore[attr-defined]
    mesh = Mesh(np.array(ordered), ("entries",))
    sharding = NamedSharding(mesh, PartitionSpec("entries"))
    sample, word = _entries(bits, multiple=len(devices))
    return jax.device_put(sample, sharding), jax.device_put(word, sharding)


def vocab_size_of(*bits: np.ndarray | None) -> int:
    """1 + the largest word id present (0 when there are no ids)."""
    top = -1
    for b in bits:
        if b is not None and b.size:
            top = max(top, int(b.max()))
    return top + 1


def check_action_bounds(action: np.ndarray, low, high) -> tuple[np.ndarray, np.ndarray]:
    a = action.shape[1]
    low = np.asarray(low, np.float64).reshape(-1) if low is not None else action.min(0)
    high = np.asarray(high, np.float64).reshape(-1) if high is not None else action.max(0)
    for name, v in (("action_low", low), ("action_high", high)):
        if v.shape != (a,):
            raise ValueError(f"{name} must have shape ({a},) to match action, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} contains NaN or inf")
    if np.any(low > high):
        raise ValueError(f"action_low must be <= action_high, got {low} and {high}")
    out = (action < low) | (action > high)
    if np.any(out):
        row, col = np.argwhere(out)[0]
        raise ValueError(
            f"action[{row}, {col}] = {action[row, col]} lies outside "
            f"[action_low, action_high] = [{low[col]}, {high[col]}]"
        )
    return low.astype(np.float32), high.astype(np.float32)


@dataclass(frozen=True)
class Prepared:
    """The validated database as device arrays (bits deduplicated)."""

    bits: Any
    real: Any
    action: Any
    reward: Any
    done: Any
    next_bits: Any
    next_real: Any
    n: int
    vocab_size: int
    real_dim: int
    reward_scale: float
    entry_sample: Any = None  # int32[E] the (sample, word) entries of ``bits`` without
    entry_word: Any = None  # int32[E]   the padding (rows are about half padding)
    words: Any = None  # uint32[n, ceil(V / 32)] ``bits`` as bitmaps (words.word_bitmap), for
    next_words: Any = None  # the walks; None where a bitmap row would outgrow an id row

    @property
    def walk_bits(self):
        """``bits`` in the walks' fastest form: the bitmaps where prepared, else the id rows."""
        return self.bits if self.words is None else self.words

    @property
    def walk_next_bits(self):
        return self.next_bits if self.next_words is None else self.next_words


def self_loops(prep: Prepared) -> jax.Array:
    """``bool[n]``: the interactions whose next percept equals their percept (the same words
    and the same real components), such as a move a wall blocked."""
    same = jnp.ones((prep.n,), bool)
    if prep.bits is not None:
        a, b = prep.bits, prep.next_bits
        width = max(a.shape[1], b.shape[1])  # the two were trimmed apart; pad is PAD_KEY
        a, b = (jnp.pad(x, ((0, 0), (0, width - x.shape[1])), constant_values=PAD_KEY)
                for x in (a, b))  # fmt: skip
        same = same & jnp.all(a == b, axis=1)
    if prep.real is not None:
        same = same & jnp.all(prep.real == prep.next_real, axis=1)
    return same


def place_like(x, given):
    """``x`` on the devices of ``given``: with its sharding where ``given`` is spread over
    several (a database given sharded), else uncommitted on the default device, as a NumPy
    input is. Every array of a one-device fit is then uncommitted: a jitted kernel's cache key
    holds its inputs' commitment, so a mix of committed and uncommitted inputs, which flips as
    the outputs of earlier kernels come in, compiles every kernel of the loop twice
    (``rj.fit_bagged`` with blocked moves staying did: 9 s of a cold 10-tree visual forest)."""
    if isinstance(given, jax.Array) and len(given.sharding.device_set) > 1:
        return jax.device_put(x, given.sharding)
    return jax.device_put(x) if isinstance(x, np.ndarray) else jnp.asarray(x)


def staying(prep: Prepared, host: Transitions, gamma: float) -> tuple[Prepared, Transitions]:
    """The database with its non-terminal self-loops (:func:`self_loops`) made terminal with
    the reward ``r / (1 - gamma)``: the return of repeating the move forever. For a learner
    whose FQI is its own (``rj.fit``, each bagged tree), their target is then that return,
    as ``fit_forest(self_loops="stay")`` gives it."""
    stay = np.asarray(self_loops(prep) & ~prep.done)
    # on the host: the same float32 division as a database given with these rewards (XLA may
    # turn the division into a product by the reciprocal, an ulp away)
    reward = np.where(stay, np.asarray(host.reward) / (1.0 - gamma), host.reward)
    host = dataclasses.replace(
        host, reward=reward.astype(np.float32), done=np.asarray(host.done) | stay
    )
    prep = dataclasses.replace(
        prep, reward=place_like(host.reward, prep.reward), done=place_like(host.done, prep.done),
        reward_scale=float(max(1.0, np.abs(host.reward).max())),
    )  # fmt: skip
    return prep, host


BITMAP_WIDTH_RATIO = 4  # bitmaps up to 4 id rows wide: one load beats a binary search (synthetic
# 10k: 79 bitmap words against 61 ids, the compatible sets' refinement about 2x faster)


def word_bitmaps(bits, next_bits, vocab_size: int):
    """``(words, next_words)``: canonical host rows as :func:`~rljc_jax.words.word_bitmap`
    makes them (``words.word_bitmap_host``), for the walks (a BIT test is then one load
    instead of a binary search: the incremental assignment of a visual fit about twice as
    fast), or ``(None, None)`` without words or where a bitmap row (``ceil(V / 32)`` words)
    would be more than ``BITMAP_WIDTH_RATIO`` id rows wide (a large vocabulary: the bitmaps
    would then outweigh the database)."""
    if bits is None or not bits.shape[1]:
        return None, None
    if -(-vocab_size // 32) > BITMAP_WIDTH_RATIO * max(bits.shape[1], next_bits.shape[1]):
        return None, None
    return word_bitmap_host(bits, vocab_size), word_bitmap_host(next_bits, vocab_size)


def prepare(data: Transitions, discrete: bool = False) -> tuple[Prepared, Transitions]:
    """Validate on the host, then place the canonical arrays on the device.

    A field given as a ``jax.Array`` keeps its placement (e.g. the database sharded over
    devices on the sample axis, ``docs/design.md`` §8): the kernels then run partitioned.
    """
    host = validate_transitions(data, discrete=discrete)
    vocab_size = vocab_size_of(host.obs.bits, host.next_obs.bits)  # repeats: the same largest id
    # canonical rows (ascending ids, padding last): the BIT test is a binary search
    bits, next_bits = _trim(unique_rows(host.obs.bits)), _trim(unique_rows(host.next_obs.bits))

    def dev(x, given):
        return None if x is None else place_like(x, given)

    obs, next_obs = data.obs, data.next_obs
    entry_sample = entry_word = None
    if bits is not None:  # the split search scores the present ids only
        entry_sample, entry_word = _place_entries(bits, obs.bits)
    prep = Prepared(
        bits=dev(bits, obs.bits),
        real=dev(host.obs.real, obs.real),
        action=dev(host.action, data.action),
        reward=dev(host.reward, data.reward),
        done=dev(host.done, data.done),
        next_bits=dev(next_bits, next_obs.bits),
        next_real=dev(host.next_obs.real, next_obs.real),
        n=host.n,
        vocab_size=vocab_size,
        real_dim=0 if host.obs.real is None else int(host.obs.real.shape[1]),
        reward_scale=float(max(1.0, np.abs(host.reward).max())),
        entry_sample=entry_sample,
        entry_word=entry_word,
    )
    words, next_words = word_bitmaps(bits, next_bits, vocab_size)
    words, next_words = dev(words, obs.bits), dev(next_words, next_obs.bits)
    return dataclasses.replace(prep, words=words, next_words=next_words), host


def subset(prep: Prepared, host: Transitions, idx: np.ndarray) -> tuple[Prepared, Transitions]:
    """The rows ``idx`` of a prepared database (a bootstrap, say), with the shapes of ``prep``:
    the same word-row width and vocabulary (so the kernels compiled for one subset serve
    every other), the entry list rebuilt from the subset's rows. A fit on it equals a fit on
    ``host.take(idx)``: the padding columns and the unused vocabulary it keeps change no
    candidate (absent words are never valid splits)."""
    idx = np.asarray(idx)
    sub = host.take(idx)
    take = lambda x: None if x is None else jnp.take(x, jnp.asarray(idx), axis=0)  # noqa: E731
    entry_sample = entry_word = None
    bits = take(prep.bits)
    if bits is not None:
        entry_sample, entry_word = _entries(np.asarray(bits))
    out = Prepared(
        bits=bits, real=take(prep.real), action=take(prep.action), reward=take(prep.reward),
        done=take(prep.done), next_bits=take(prep.next_bits), next_real=take(prep.next_real),
        n=int(idx.shape[0]), vocab_size=prep.vocab_size, real_dim=prep.real_dim,
        reward_scale=float(max(1.0, np.abs(sub.reward).max())),
        entry_sample=entry_sample, entry_word=entry_word, words=take(prep.words),
        next_words=take(prep.next_words),
    )  # fmt: skip
    return out, sub


def query_percepts(obs: Percepts, has_bits: bool, real_dim: int, name: str = "obs"):
    """Validate query percepts against what a model was trained on; device arrays."""
    p = validate_percepts(obs, name)
    if has_bits and p.bits is None:
        raise ValueError(f"{name}.bits is missing: the model was trained on visual words")
    if real_dim and p.real is None:
        raise ValueError(f"{name}.real is missing: the model was trained on {real_dim} components")
    if p.real is not None and real_dim and p.real.shape[1] != real_dim:
        raise ValueError(f"{name}.real has {p.real.shape[1]} components, model has {real_dim}")
    bits = jnp.asarray(p.bits) if has_bits else None
    real = jnp.asarray(p.real) if real_dim else None
    return bits, real, p.n


def query_action(action, n: int, action_dim: int) -> np.ndarray:
    """Validate query actions ``float32[n, action_dim]`` (shape, finiteness)."""
    action = np.asarray(action, np.float32)
    if action.shape != (n, action_dim):
        raise ValueError(f"action must have shape ({n}, {action_dim}), got {action.shape}")
    if not np.all(np.isfinite(action)):
        raise ValueError("action contains NaN or inf")
    return action
