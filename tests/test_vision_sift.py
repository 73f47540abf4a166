"""Vocabulary (Eq. 11): statistics, the leader rule against a loop oracle, cache, real path."""

import numpy as np
import pytest

from rljc_jax.vision import (
    DEFAULT_EPSILON,
    build_vocabulary,
    cache_dir,
    match_descriptors,
    percepts_from_images,
    sift_features,
)
from rljc_jax.vision import sift as sift_mod


def test_statistics(vocab):
    p, v = vocab.n_keypoints, vocab.size
    # Measured on seed 0: 4,783 keypoints, 2,266 distinct features (paper: 5,520 and 2,467).
    assert 4000 <= p <= 6000, p
    assert 0.35 * p <= v <= 0.6 * p, (v, p)
    assert vocab.epsilon == DEFAULT_EPSILON
    assert vocab.descriptors.shape == (v, 128) and vocab.descriptors.dtype == np.float32
    assert vocab.keypoint_xy.shape == (p, 2) and vocab.keypoint_ids.dtype == np.int32
    assert (vocab.keypoint_xy >= -0.5).all() and (vocab.keypoint_xy < 1279.5).all()


@pytest.mark.slow  # SIFT on the whole tapestry
def test_keypoint_ids_are_every_feature_within_epsilon(tapestry, vocab):
    _, desc = sift_features(tapestry)
    ids = vocab.keypoint_ids
    n = (ids >= 0).sum(1)
    assert (n >= 1).all()  # every keypoint exhibits at least one feature
    assert all(
        (np.diff(r[r >= 0]) > 0).all() and (r[k:] == -1).all() for r, k in zip(ids, n, strict=True)
    )
    # Every id is used, and the leaders (the keypoints whose descriptor is a feature) carry theirs.
    assert set(np.unique(ids[ids >= 0])) == set(range(vocab.size))
    d = np.linalg.norm(desc[:, None, :] - vocab.descriptors[None, :200, :], axis=2)
    leader_of = d.argmin(0)
    assert np.allclose(d[leader_of, np.arange(200)], 0)
    assert all(v in ids[i] for v, i in enumerate(leader_of))
    # Row i is exactly the set of features within epsilon of descriptor i (Eq. 11), on a sample.
    rng = np.random.default_rng(0)
    for i in rng.choice(len(desc), 300, replace=False):
        row = ids[i][ids[i] >= 0]
        assert np.array_equal(row, match_descriptors(desc[i : i + 1], vocab)), i
    # Distinct features are at least epsilon apart from each other.
    dv = np.linalg.norm(vocab.descriptors[:400, None] - vocab.descriptors[None, :400], axis=2)
    assert dv[~np.eye(400, dtype=bool)].min() >= vocab.epsilon * (1 - 1e-4)


def _leaders_loop(desc, eps):
    """Sequential greedy leader clustering, the obviously-correct oracle."""
    leaders = []
    for i, d in enumerate(desc):
        if all(np.linalg.norm(d - desc[j]) >= eps for j in leaders):
            leaders.append(i)
    return np.array(leaders)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_leader_rounds_equal_the_sequential_rule(seed):
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(12, 8)).astype(np.float32)
    desc = centres[rng.integers(12, size=300)] + 0.4 * rng.normal(size=(300, 8)).astype(np.float32)
    for eps in (0.8, 1.5, 3.0):
        ei, ej = sift_mod.epsilon_pairs(desc, eps)
        got = np.nonzero(sift_mod.leader_clustering(len(desc), ei, ej))[0]
        assert np.array_equal(got, _leaders_loop(desc, eps)), (seed, eps)


def test_cache_roundtrip_stale_and_corrupt(tapestry, vocab, tmp_path, monkeypatch):
    a = build_vocabulary(tapestry, cache=tmp_path)
    (path,) = tmp_path.glob("vocab_*.npz")
    assert np.array_equal(a.keypoint_ids, vocab.keypoint_ids)

    def no_sift(_):
        raise AssertionError("SIFT ran although the cache is valid")

    with monkeypatch.context() as m:
        m.setattr(sift_mod, "sift_features", no_sift)
        b = build_vocabulary(tapestry, cache=tmp_path)
    assert np.array_equal(b.descriptors, a.descriptors) and b.epsilon == a.epsilon
    # Corrupt file: rebuilt and rewritten.
    path.write_bytes(b"not an npz at all")
    c = build_vocabulary(tapestry, cache=tmp_path)
    assert np.array_equal(c.keypoint_ids, a.keypoint_ids)
    assert sift_mod._load_cached(path, path.stem[len("vocab_") :]) is not None
    # Stale file (built for other data under this name): rebuilt.
    with np.load(path) as z:
        fields = dict(z)
    fields["key"] = np.array("something else")
    fields["descriptors"] = fields["descriptors"][:3]
    np.savez(path, **fields)
    d = build_vocabulary(tapestry, cache=tmp_path)
    assert d.size == a.size
    # Another epsilon is another file.
    build_vocabulary(tapestry, epsilon=150.0, cache=tmp_path)
    assert len(list(tmp_path.glob("vocab_*.npz"))) == 2


def test_cache_dir_env(monkeypatch, tmp_path):
    monkeypatch.setenv("RLJC_CACHE_DIR", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    monkeypatch.delenv("RLJC_CACHE_DIR")
    assert cache_dir().name == "rljc_jax"


def test_percepts_from_images(tapestry, vocab):
    blank = np.zeros((100, 80, 3), np.uint8)
    tile = np.ascontiguousarray(tapestry[128:256, 256:384])
    p = percepts_from_images([blank, tile, tapestry[:300, :300]], vocab)
    bits = p.bits
    assert bits.dtype == np.int32 and bits.shape[0] == 3
    assert (bits[0] == -1).all()
    for row in bits[1:]:
        ids = row[row >= 0]
        assert ids.size > 5 and (np.diff(ids) > 0).all() and (row[ids.size :] == -1).all()
    assert percepts_from_images([blank], vocab).bits.shape == (1, 1)
    with pytest.raises(ValueError, match="width"):
        percepts_from_images([tile], vocab, width=2)
    with pytest.raises(TypeError, match="uint8"):
        percepts_from_images([tile.astype(np.float32)], vocab)
    with pytest.raises(ValueError, match="epsilon"):
        build_vocabulary(tapestry, epsilon=0.0, cache=False)


def test_words_in_cells_are_each_feature_at_each_keypoints_place(tapestry, vocab):
    """``cells``: a feature within epsilon of a keypoint's descriptor is the word ``feature *
    cells**2 + cell``, the keypoint's cell of the grid (row-major), against a loop over the
    keypoints; merging the places gives the plain words back."""
    tile = np.ascontiguousarray(tapestry[128:256, 256:448])  # 128 rows, 192 columns
    xy, desc = sift_features(tile)
    for cells in (1, 3):
        got = sift_mod.match_in_cells(xy, desc, vocab, cells, tile.shape)
        want = set()
        for (x, y), d in zip(xy, desc, strict=True):
            cell = min(int(y * cells / 128), cells - 1) * cells + min(int(x * cells / 192),
                                                                      cells - 1)  # fmt: skip
            want |= {int(j) * cells**2 + cell for j in match_descriptors(d[None], vocab)}
        np.testing.assert_array_equal(got, sorted(want))
    bits = percepts_from_images([tile], vocab, cells=3).bits[0]
    plain = percepts_from_images([tile], vocab).bits[0]
    np.testing.assert_array_equal(np.unique(bits[bits >= 0] // 9), plain[plain >= 0])
