"""The forest growth's BIT search by histogram subtraction (rljc_jax.word_store) against a NumPy
oracle, over several rounds of random splits, and the growth it drives against the full passes."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rljc_jax.word_store import empty_store, relations, row_chunks, store_buffer, store_round
from rljc_jax.words import PAD_KEY

NS = 16  # leaf slots (segments) of the test trees


def oracle(y, segment, rows, searched, vocab, min_leaf):
    """Per segment: the score of every word (float64; -inf where not valid) and the number of
    valid words, from the samples themselves."""
    scores = np.full((NS, vocab), -np.inf)
    n_valid = np.zeros(NS, int)
    stats = {}
    for g in np.flatnonzero(searched):
        idx = np.flatnonzero(segment == g)
        r = y[idx].astype(np.float64) - y[idx].mean(dtype=np.float64)
        n = len(idx)
        for w in range(vocab):
            has = (rows[idx] == w).any(axis=1)
            nt = int(has.sum())
            if nt < min_leaf or n - nt < min_leaf:
                continue
            st_ = r[has].sum()
            mt, mf = st_ / nt, (r.sum() - st_) / (n - nt)
            scores[g, w] = nt * (n - nt) / n * (mt - mf) ** 2
            stats[g, w] = (nt, st_)
            n_valid[g] += 1
    return scores, n_valid, stats


def _aliased(y, segment, min_leaf):
    out = np.zeros(NS, bool)
    for g in range(NS):
        v = y[segment == g]
        out[g] = len(v) >= 2 * min_leaf and np.var(v.astype(np.float64)) > 1e-9
    return out


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([1, 2, 3]), st.booleans())
def test_rounds_of_subtraction_give_the_oracles_candidates(seed, min_leaf, all_open):
    rng = np.random.default_rng(seed)
    t, n, vocab, k = 2, 80, 8, 40  # fixed shapes: one compilation
    rows = np.full((t, n, k), PAD_KEY, np.int32)
    for b in range(t):
        for i in range(n):
            ids = np.sort(rng.choice(vocab, int(rng.integers(0, min(vocab, k) + 1)), False))
            rows[b, i, : len(ids)] = ids
    y = rng.normal(0, 1, (t, n)).astype(np.float32) + 2.0 * (rows == 1).any(2)
    chunks = row_chunks(jnp.asarray(rows))
    segment = np.zeros((t, n), np.int32)
    n_leaves = np.ones(t, int)
    born = sibling = jnp.full((t, NS), -1, jnp.int32)
    slots = 2 * NS
    prev = empty_store(store_buffer(t, slots, vocab), vocab, NS)
    open_segments = np.zeros((t, NS), bool)
    open_segments[:, 0] = True
    for _ in range(4):
        ops = None if all_open else jnp.asarray(open_segments)
        before = np.asarray(prev.slot)
        bit, prev, used = store_round(
            jnp.asarray(y), jnp.asarray(segment), ops, born, sibling, jnp.asarray(rows),
            jnp.asarray(chunks), prev, jnp.float32(1e-9), jnp.float32(min_leaf),
            num_segments=NS, vocab_size=vocab, slots=slots,
        )  # fmt: skip
        assert int(used) <= slots
        slot = np.asarray(prev.slot)
        for b in range(t):  # the classes stored hold distinct slots
            held = slot[b][slot[b] >= 0]
            assert len(set(held.tolist())) == len(held)
            # a split parent's slot, if still held, is held by one of its two children
            for g in np.flatnonzero((np.asarray(born)[b] >= 0) & (slot[b] >= 0)):
                parent = before[b][np.asarray(born)[b, g]]
                if parent >= 0 and slot[b, g] != parent:
                    assert parent not in held or slot[b, np.asarray(sibling)[b, g]] == parent
        score, word, n_true, sum_true, n_valid = (np.asarray(f) for f in bit)
        for b in range(t):
            searched = _aliased(y[b], segment[b], min_leaf)
            if not all_open:
                searched &= open_segments[b]
            want, want_valid, stats = oracle(y[b], segment[b], rows[b], searched, vocab, min_leaf)
            np.testing.assert_array_equal(n_valid[b][searched], want_valid[searched])
            for g in np.flatnonzero(searched & (want_valid > 0)):
                best = want[g].max()
                w = int(word[b, g])
                # the chosen word scores the best (up to float32 rounding; ties: any of them)
                assert want[g, w] >= best - 1e-4 * (1 + abs(best)), (b, g, w, want[g])
                np.testing.assert_allclose(score[b, g], best, rtol=1e-3, atol=1e-4)
                nt, st_ = stats[g, w]
                assert n_true[b, g] == nt
                np.testing.assert_allclose(sum_true[b, g], st_, rtol=1e-3, atol=1e-3)
            assert np.all(np.isneginf(score[b][~searched]))
        # split some leaves at random: a random half of each split leaf's samples moves
        split = np.zeros((t, NS), bool)
        new_leaf = np.zeros((t, NS), np.int32)
        for b in range(t):
            for g in range(n_leaves[b]):
                if n_leaves[b] < NS and rng.random() < 0.6:
                    members = np.flatnonzero(segment[b] == g)
                    if len(members) < 2:
                        continue
                    moved = members[rng.random(len(members)) < rng.uniform(0.1, 0.9)]
                    split[b, g], new_leaf[b, g] = True, n_leaves[b]
                    segment[b, moved] = n_leaves[b]
                    n_leaves[b] += 1
        rel = [relations(jnp.asarray(split[b]), jnp.asarray(new_leaf[b]), NS) for b in range(t)]
        born = jnp.stack([r[0] for r in rel])
        sibling = jnp.stack([r[1] for r in rel])
        open_segments = np.asarray(born) >= 0


def test_relations_name_each_childs_parent_and_sibling():
    split = jnp.asarray([True, False, True, False])
    new_leaf = jnp.asarray([4, 0, 5, 0], jnp.int32)
    born, sibling = relations(split, new_leaf, 8)
    np.testing.assert_array_equal(born, [0, -1, 2, -1, 0, 2, -1, -1])
    np.testing.assert_array_equal(sibling, [4, -1, 5, -1, 0, 2, -1, -1])


@pytest.mark.slow  # 12 forest growths, about 50 s cold: make test runs it, make test-fast not
@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([16, 512]))
def test_a_growth_by_subtraction_grows_the_full_passes_trees(seed, min_slots):
    """The forest's growth by subtraction makes the full BIT passes' trees: the same leaves
    and rounds, and the same partition of every tree's samples. (A leaf's ids may differ: a
    word whose samples in a class are the complement of another's scores the same partition
    with the sides swapped; the two sums of that exact tie round differently.) With
    ``min_slots`` 16 the store outgrows its buffers from 16 slots and starts empty."""
    from rljc_jax import FOREST_CONFIG
    from rljc_jax.forest_fit import _Grower

    prep, idx, low, high, y = _growth_case(seed, n=300)
    config = FOREST_CONFIG.replace(min_leaf_size=3, action_splits=bool(seed % 2))
    grown = []
    for subtract in (True, False):
        g = _Grower(prep, config, idx, low, high, subtract=subtract)
        g.min_slots = min_slots
        assert g.stored == subtract
        trees, n_nodes, n_leaves, leaf, rounds = g.grow(y)
        grown.append((_partition(np.asarray(leaf)), np.asarray(n_leaves), rounds))
    for a, b in zip(*grown, strict=True):
        np.testing.assert_array_equal(a, b)
    assert grown[0][1].max() > 2  # the trees did grow


def _growth_case(seed: int, n: int):
    """A random database of ``n`` interactions, 3 trees' bootstraps and targets on which
    visual word 2 matters: ``(prep, idx, low, high, y float32[3, n])``."""
    import jax
    from helpers import random_data

    from rljc_jax import _prep
    from rljc_jax.forest_fit import tree_samples

    rng = np.random.default_rng(seed)
    data = random_data(rng, n=n)
    prep, host = _prep.prepare(data, discrete=False)
    low, high = _prep.check_action_bounds(host.action, None, None)
    idx = tree_samples(jax.random.key(seed), 3, prep.n, True)
    y = jnp.asarray(rng.normal(0, 2, (3, prep.n)), jnp.float32)
    y = y + 3.0 * jnp.asarray(np.asarray(prep.bits)[np.asarray(idx)] == 2).any(2)
    return prep, idx, low, high, y


def _partition(leaf):
    """Each tree's leaf ids renamed in the order of their first sample."""
    out = np.empty_like(leaf)
    for b, row in enumerate(leaf):
        _, first, inverse = np.unique(row, return_index=True, return_inverse=True)
        out[b] = np.argsort(np.argsort(first))[inverse]
    return out


@pytest.mark.parametrize("seed", [1, 4])
def test_a_compacted_growth_grows_the_same_trees(seed, monkeypatch):
    """Rounds on the samples that can still split only (``_Grower.grow``'s compaction, here
    from 600 rows a tree to 128) make the same trees as rounds on every sample: the same
    leaves and rounds, and the same partition of every tree's samples (a float tie may swap a
    split's sides: the compacted prefix sums round differently)."""
    from rljc_jax import FOREST_CONFIG, forest_fit
    from rljc_jax.forest_fit import _Grower

    sizes = []
    compact = forest_fit._compact

    def spy(*args, **kw):
        sizes.append(kw["size"])
        return compact(*args, **kw)

    monkeypatch.setattr(forest_fit, "_compact", spy)
    prep, idx, low, high, y = _growth_case(seed, n=600)
    config = FOREST_CONFIG.replace(min_leaf_size=2)
    grown = []
    for compact_from in (0, 10**9):
        g = _Grower(prep, config, idx, low, high)
        g.compact_from, g.min_compact = compact_from, 128
        trees, n_nodes, n_leaves, leaf, rounds = g.grow(y)
        grown.append((_partition(np.asarray(leaf)), np.asarray(n_leaves), rounds))
    assert sizes == [128]  # compacted once, the other growth not at all
    for a, b in zip(*grown, strict=True):
        np.testing.assert_array_equal(a, b)
    assert grown[0][1].min() > 100  # the trees did grow
