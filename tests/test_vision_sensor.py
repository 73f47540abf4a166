"""The jitted sensor: against a NumPy oracle, against the real SIFT path, and observability."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rljc_jax.types import Percepts
from rljc_jax.vision import (
    crop_window,
    make_sensor,
    max_pairs_in_window,
    percepts_from_images,
    window_origin,
)
from rljc_jax.words import bitmap_rows, word_bitmap

pytestmark = pytest.mark.optimized  # compute-bound solves and sensing (tests/conftest.py)

STEP = 0.05


@pytest.fixture(scope="module")
def sense(vocab):
    return make_sensor(vocab)


def _oracle(vocab, positions, window):
    """Per position, the sorted ids of the keypoints whose pixel lies in the window (loops)."""
    pix = np.floor(vocab.keypoint_xy + 0.5)
    out = []
    for c0, r0 in np.asarray(window_origin(positions, window)):
        inside = (
            (pix[:, 0] >= c0) & (pix[:, 0] < c0 + window) & (pix[:, 1] >= r0)
            & (pix[:, 1] < r0 + window)
        )  # fmt: skip
        ids = vocab.keypoint_ids[inside]
        out.append(np.unique(ids[ids >= 0]))
    return out


def _sets(bits):
    return [frozenset(r[r >= 0].tolist()) for r in np.asarray(bits)]


def test_shapes_sorted_unique_padding(sense):
    pos = jax.random.uniform(jax.random.key(0), (2000, 2))
    p = sense(pos)
    assert isinstance(p, Percepts) and p.real is None
    bits = np.asarray(p.bits)
    assert bits.shape == (2000, sense.k_max) and bits.dtype == np.int32
    n = (bits >= 0).sum(1)
    for row, k in zip(bits, n, strict=True):
        assert (np.diff(row[:k]) > 0).all() and (row[k:] == -1).all()
    assert n.min() > 0  # a window always sees an object


def test_matches_oracle_including_edges(vocab, sense):
    rng = np.random.default_rng(1)
    pos = np.concatenate(
        [
            rng.uniform(0, 1, (300, 2)),
            [[0, 0], [1, 1], [0, 1], [1, 0], [0.5, 0], [0.5, 1], [0.0, 0.5], [1.0, 0.3]],
            rng.uniform(-0.2, 1.2, (100, 2)),
            [[-1.0, 0.5], [2.0, 2.0]],  # far outside: black, nothing
        ]
    ).astype(np.float32)
    got = np.asarray(sense(pos).bits)
    want = _oracle(vocab, pos, sense.window)
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g[g >= 0], w)
    assert (got[-2:] == -1).all()
    # single position and vmapped forms agree; counts agree
    assert np.array_equal(np.asarray(sense.single(jnp.asarray(pos[5]))), got[5])
    assert np.array_equal(np.asarray(sense.count(pos)), (got >= 0).sum(1))
    # the bitmap form holds the same ids (vocabulary-wide), and is what word_bitmap makes
    words = np.asarray(sense.words(pos))
    assert words.dtype == np.uint32 and words.shape == (pos.shape[0], -(-vocab.size // 32))
    assert np.array_equal(words, np.asarray(word_bitmap(got, vocab.size)))
    back = bitmap_rows(words)
    for g, b in zip(got, back, strict=True):
        assert np.array_equal(g[g >= 0], b[b >= 0])


def test_determinism_and_no_retrace(vocab, sense):
    pos = jax.random.uniform(jax.random.key(3), (500, 2))
    a = np.asarray(sense(pos).bits)
    b = np.asarray(make_sensor(vocab)(pos).bits)
    assert np.array_equal(a, b)
    before = sense._cache_size()
    sense(pos + 0.01)
    assert sense._cache_size() == before


def test_bad_positions_get_a_clear_error(sense):
    with pytest.raises(ValueError, match=r"shape \(m, 2\)"):
        sense(np.zeros((4, 3), np.float32))
    one = np.asarray(sense(np.array([0.5, 0.5], np.float32)).bits)
    assert one.shape == (1, sense.k_max)


def test_composes_with_scan(sense):
    """sense inside lax.scan, as in a rollout with a policy."""

    def step(carry, _):
        pos, total = carry
        bits = sense(pos).bits
        heading = (bits.max(axis=1) % 360).astype(jnp.float32) * (jnp.pi / 180)
        pos = jnp.clip(pos + STEP * jnp.stack([jnp.cos(heading), jnp.sin(heading)], 1), 0, 1)
        return (pos, total + (bits >= 0).sum()), bits[:, 0]

    @jax.jit
    def rollout(pos):
        return jax.lax.scan(step, (pos, jnp.int32(0)), None, length=5)

    (pos, total), first = rollout(jax.random.uniform(jax.random.key(4), (64, 2)))
    assert first.shape == (5, 64) and int(total) > 64 * 5 * 10


def test_k_max_bound(vocab, sense):
    bound = max_pairs_in_window(vocab, sense.window)
    assert bound <= sense.k_max < bound + 8
    counts = np.asarray(sense.count(jax.random.uniform(jax.random.key(5), (20000, 2))))
    assert counts.max() <= sense.k_max
    with pytest.raises(ValueError, match="overflow"):
        make_sensor(vocab, k_max=bound - 1)


def test_fast_sensor_against_real_path(tapestry, vocab, sense):
    """Crop the window (black outside), run SIFT, match within epsilon: Jaccard with `sense`.

    Measured on seed 0, 200 positions: mean Jaccard 0.71 (5 %: 0.53, median 0.73). They differ
    because SIFT on a crop loses keypoints within a few pixels of the crop border and sees fewer
    octaves, descriptors near the border change, and new keypoints appear on the cut edges.
    """
    pos = np.random.default_rng(7).uniform(0, 1, (200, 2)).astype(np.float32)
    crops = crop_window(tapestry, pos, sense.window)
    assert crops[0].shape == (sense.window, sense.window, 3)
    real = _sets(percepts_from_images(crops, vocab).bits)
    fast = _sets(sense(pos).bits)
    jac = np.array([len(a & b) / max(len(a | b), 1) for a, b in zip(fast, real, strict=True)])
    assert jac.mean() > 0.65, jac.mean()
    assert np.median(jac) > 0.65 and jac.min() > 0.2


def test_crop_window_is_black_outside(tapestry):
    (c,) = crop_window(tapestry, np.array([[0.0, 1.0]], np.float32), 192)
    assert c[:95].max() == 0 and c[:, :95].max() == 0
    assert np.array_equal(c[96:, 96:], tapestry[:96, :96])


@pytest.mark.slow  # the sensor at 120,000 positions
def test_observability(sense):
    """Positions more than one step apart almost never see the same feature set.

    Measured on seed 0 (40,000 pairs each): identical sets for 0 of the uniformly random pairs
    more than 0.05 apart, and for 0.005 % (2 of ~38,000) of the pairs 0.05..0.10 apart (near the
    tapestry edge); pairs 0.001 apart (1.3 px) are identical 50 % of the time (small displacements
    are not observable, as the paper says).
    """
    key1, key2, key3, key4 = jax.random.split(jax.random.key(11), 4)
    n = 40000
    a = jax.random.uniform(key1, (n, 2))
    b = jax.random.uniform(key2, (n, 2))
    far = jnp.linalg.norm(a - b, axis=1) > STEP
    ang = jax.random.uniform(key3, (n,)) * 2 * jnp.pi
    r = STEP * (1 + jax.random.uniform(key4, (n,)))
    c = jnp.clip(a + r[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], 1), 0, 1)
    near = jnp.linalg.norm(a - c, axis=1) > STEP
    sa, sb, sc = (np.asarray(sense(x).bits) for x in (a, b, c))
    same_far = (sa == sb).all(1)[np.asarray(far)].mean()
    same_near = (sa == sc).all(1)[np.asarray(near)].mean()
    tiny = np.asarray(sense(jnp.clip(a + 0.001 * jnp.cos(ang)[:, None], 0, 1)).bits)
    same_tiny = (sa == tiny).all(1).mean()
    assert same_far <= 1e-3 and same_near <= 1e-3, (same_far, same_near)
    print(f"observability: far {same_far:.5f} near {same_near:.5f} tiny {same_tiny:.3f}")
    assert same_tiny > 0.2  # the test can tell identical sets apart from distinct ones
