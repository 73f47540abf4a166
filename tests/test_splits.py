"""``rljc_jax.splits``: the split search against the NumPy oracle (``rljc_jax.testing.reference``)
and its own one-pass form, on random small trees."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import random_data, random_tree, seeds, splits
from hypothesis import given, settings
from hypothesis import strategies as st

from rljc_jax import RLJCConfig
from rljc_jax._prep import prepare
from rljc_jax.splits import choose_splits
from rljc_jax.testing import reference
from rljc_jax.tree import ACTION, BIT, LEAF, REAL


def _partition_score(res, mask):
    def sse(x):
        return float(np.sum((x - x.mean()) ** 2)) if len(x) else 0.0

    return sse(res) - sse(res[mask]) - sse(res[~mask])


def _partition_within(res, mask):
    """The within sum of squares of a partition (the t-test's pooled variance times its
    degrees of freedom)."""
    return sum(float(np.sum((x - x.mean()) ** 2)) for x in (res[mask], res[~mask]) if len(x))


def _mask_of(kind, index, threshold, bits, real, action):
    if kind == BIT:
        return np.array([index in set(row.tolist()) for row in bits])
    col = real[:, index] if kind == REAL else action[:, index]
    return col < np.float32(threshold)


@settings(max_examples=40, deadline=None)
@given(seeds, splits, st.sampled_from([1, 3, 6]), st.booleans(), st.booleans(),
       st.sampled_from([None, 1e-4]))  # fmt: skip
def test_chosen_split_matches_oracle(seed, n_splits, min_leaf, structured, random_cuts,
                                     action_alpha):  # fmt: skip
    """The split search against the oracle, with every partition a candidate or (random
    cuts) one per column at a random point of each class's range; with or without the
    stricter gate of action tests (and its fall back to the best percept test)."""
    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    data = random_data(rng)
    leaf = reference.assign_leaves(tree, data.obs.bits, data.obs.real, data.action)
    res = rng.normal(0, 1, len(leaf))
    if structured:  # plant a real effect so that some splits are accepted
        res = res * 0.1 + 2.0 * (data.action[:, 0] < 0.5) + 1.5 * (data.obs.bits == 3).any(1)
    res = res.astype(np.float32)
    config = RLJCConfig(min_leaf_size=min_leaf, action_alpha=action_alpha)
    prep, _ = prepare(data)
    n_columns = data.obs.real.shape[1] + data.action.shape[1]
    cuts = rng.uniform(size=(tree.leaf_capacity, n_columns)).astype(np.float32)
    cuts = cuts if random_cuts else None
    choice = choose_splits(
        jnp.asarray(res),
        jnp.asarray(leaf, jnp.int32),
        prep.bits,
        prep.real,
        prep.action,
        num_segments=tree.leaf_capacity,
        vocab_size=prep.vocab_size,
        tau=config.tau,
        alpha=config.alpha,
        min_leaf_size=config.min_leaf_size,
        cuts=None if cuts is None else jnp.asarray(cuts),
        action_alpha=action_alpha,
    )
    res64 = res.astype(np.float64)
    for lf in range(tree.n_leaves):
        idx = np.flatnonzero(leaf == lf)
        b, r, a = data.obs.bits[idx], data.obs.real[idx], data.action[idx]
        leaf_cuts = None if cuts is None else cuts[lf]
        want = reference.best_split(res64[idx], b, r, a, config, leaf_cuts)
        if action_alpha is not None:  # too near the strict gate to tell float32 from float64
            free = reference.best_split(res64[idx], b, r, a, config.replace(action_alpha=None),
                                        leaf_cuts)  # fmt: skip
            level = action_alpha / max(free["n_candidates"], 1)
            if free["kind"] == ACTION and abs(np.log(max(free["p_value"], 1e-300) / level)) < 0.1:
                continue
        assert bool(choice.aliased[lf]) == want["aliased"]
        if not want["aliased"]:
            assert not bool(choice.accept[lf])
            continue
        assert int(choice.n_candidates[lf]) == want["n_candidates"]
        kind = int(choice.kind[lf])
        if want["kind"] == LEAF:
            assert kind == LEAF or float(choice.score[lf]) < 1e-4
            continue
        assert kind in (BIT, REAL, ACTION)
        # the kernel's split, re-scored exactly, is as good as the oracle's best
        mask = _mask_of(kind, int(choice.index[lf]), float(choice.threshold[lf]), b, r, a)
        np.testing.assert_allclose(
            _partition_score(res64[idx], mask), want["score"], rtol=1e-3, atol=1e-4
        )
        np.testing.assert_allclose(float(choice.score[lf]), want["score"], rtol=1e-3, atol=1e-4)
        np.testing.assert_allclose(int(choice.n_true[lf]), mask.sum())
        level = config.alpha / max(want["n_candidates"], 1)
        if action_alpha is not None and kind == ACTION:
            level = min(config.alpha, action_alpha) / max(want["n_candidates"], 1)
        # float32 p-values lose precision when the split leaves little variance on its sides
        # (the within sum of squares is the total minus the score): the tolerance follows
        # that condition number (3 samples with a clean step give 1e5)
        within = _partition_within(res64[idx], mask)
        rtol = 2e-2 + 20 * np.finfo(np.float32).eps * want["score"] / max(within, 1e-300)
        if abs(np.log(max(want["p_value"], 1e-300)) - np.log(level)) > 0.05 + rtol:
            assert bool(choice.accept[lf]) == want["accept"]
            if want["p_value"] > 1e-30 and rtol < 0.5:
                np.testing.assert_allclose(float(choice.p_value[lf]), want["p_value"], rtol=rtol)


@settings(max_examples=25, deadline=None)
@given(seeds, splits, st.sampled_from([1, 3]))
def test_sparse_entries_give_the_dense_rows_choice(seed, n_splits, min_leaf):
    """The fit scores BIT candidates from ``prepare``'s padded (sample, word) entry list; it
    must choose exactly what the dense ``n x k`` rows give."""
    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    data = random_data(rng)
    leaf = reference.assign_leaves(tree, data.obs.bits, data.obs.real, data.action)
    res = (rng.normal(0, 1, len(leaf)) + 1.5 * (data.obs.bits == 3).any(1)).astype(np.float32)
    prep, _ = prepare(data)
    assert prep.entry_word.shape[0] <= prep.bits.size  # never longer than the dense rows
    kwargs = dict(
        num_segments=tree.leaf_capacity, vocab_size=prep.vocab_size, tau=1e-6, alpha=0.05,
        min_leaf_size=min_leaf,
    )  # fmt: skip
    args = (jnp.asarray(res), jnp.asarray(leaf, jnp.int32), prep.bits, prep.real, prep.action)
    dense = choose_splits(*args, **kwargs)
    sparse = choose_splits(*args, **kwargs, entries=(prep.entry_sample, prep.entry_word))
    for name in ("accept", "kind", "index", "n_candidates", "n_true"):
        np.testing.assert_array_equal(getattr(sparse, name), getattr(dense, name), err_msg=name)
    np.testing.assert_allclose(sparse.score, dense.score, rtol=1e-5, atol=1e-6)


@settings(max_examples=20, deadline=None)
@given(seeds, splits, st.sampled_from([1, 2, 3]))
def test_chunked_bit_passes_and_kept_orders_give_the_one_pass_choice(seed, n_splits, chunk):
    """The fit scores BIT candidates a chunk of aliased segments per pass, and threshold
    candidates from orders it keeps up to date; both must give the one-pass choice."""
    from rljc_jax.splits import bit_candidates, bit_search, segment_orders

    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    data = random_data(rng)
    leaf = reference.assign_leaves(tree, data.obs.bits, data.obs.real, data.action)
    res = (rng.normal(0, 1, len(leaf)) + 1.5 * (data.obs.bits == 3).any(1)).astype(np.float32)
    prep, _ = prepare(data)
    res, seg = jnp.asarray(res), jnp.asarray(leaf, jnp.int32)
    kwargs = dict(num_segments=tree.leaf_capacity, vocab_size=prep.vocab_size, tau=1e-6,
                  min_leaf_size=1)  # fmt: skip
    entries = (prep.entry_sample, prep.entry_word)
    one = choose_splits(res, seg, prep.bits, prep.real, prep.action, alpha=0.05, **kwargs)
    n_aliased = int(np.sum(np.asarray(one.aliased)))
    bit = bit_candidates(res, seg, entries, n_aliased=n_aliased, chunk=chunk, **kwargs)
    search = jax.jit(bit_search, static_argnames=("num_segments", "vocab_size", "chunk", "blocks"))
    for blocks in (1, 3):  # the passes counted by the device, the scatter in blocks or not:
        on_device = search(res, seg, entries, chunk=chunk, blocks=blocks, **kwargs)
        for got, want in zip(on_device, bit, strict=True):  # the host's passes exactly
            np.testing.assert_array_equal(got, want)
    columns = jnp.concatenate([prep.real, prep.action], axis=1)
    orders = segment_orders(columns, seg)
    chunked = choose_splits(res, seg, prep.bits, prep.real, prep.action, alpha=0.05, bit=bit,
                            orders=orders, **kwargs)  # fmt: skip
    for name in ("accept", "kind", "index", "threshold", "n_candidates", "n_true", "p_value"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(one, name), err_msg=name)


def test_the_bit_scatter_in_blocks_gives_the_same_sums_bit_for_bit():
    """On the CPU a BIT pass scatters its entries in cache-sized blocks (1024-aligned, the
    last one overlapping the one before and masked): the same candidates, bit for bit, as
    one scatter and as the host's passes, here with 3 and 7 blocks over about 12k entries."""
    from rljc_jax.splits import bit_candidates, bit_search

    rng = np.random.default_rng(11)
    data = random_data(rng, n=3000)
    prep, _ = prepare(data)
    entries = (prep.entry_sample, prep.entry_word)
    assert entries[0].shape[0] > 7 * 1024
    seg = jnp.asarray(rng.integers(0, 16, 3000), jnp.int32)
    res = jnp.asarray(rng.normal(0, 1, 3000).astype(np.float32))
    kwargs = dict(num_segments=16, vocab_size=prep.vocab_size, tau=1e-6, min_leaf_size=2)
    want = bit_candidates(res, seg, entries, n_aliased=16, chunk=4, **kwargs)
    search = jax.jit(bit_search, static_argnames=("num_segments", "vocab_size", "chunk", "blocks"))
    for blocks in (1, 3, 7):
        got = search(res, seg, entries, chunk=4, blocks=blocks, **kwargs)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w, err_msg=f"{blocks} blocks")


def test_threshold_partition_survives_float32_rounding():
    """Two adjacent float32 values: the midpoint rounds onto the lower one; the kernel must use
    the upper value so that ``x < t`` puts exactly the lower sample on the true side."""
    lo = np.float32(1.0)
    hi = np.nextafter(lo, np.float32(2.0))
    x = np.array([[lo], [hi]] * 10, np.float32)
    res = np.array([0.0, 1.0] * 10, np.float32)
    choice = choose_splits(
        jnp.asarray(res),
        jnp.zeros(20, jnp.int32),
        None,
        None,
        jnp.asarray(x),
        num_segments=2,
        vocab_size=0,
        tau=1e-6,
        alpha=0.05,
        min_leaf_size=1,
    )
    t = np.float32(choice.threshold[0])
    assert int(choice.kind[0]) == ACTION and bool(choice.accept[0])
    assert lo < t and not hi < t
    assert int(choice.n_true[0]) == 10


def test_t_test_is_clean_at_zero_variance():
    """Deterministic residuals: exact decisions (0 or 1), never NaN; otherwise scipy's p."""
    from scipy import stats

    from rljc_jax.splits import t_test_pvalue

    n1 = jnp.asarray([5.0, 5.0, 1.0, 30.0])
    n2 = jnp.asarray([7.0, 7.0, 1.0, 40.0])
    diff = jnp.asarray([2.0, 0.0, 1.0, 0.5])
    within = jnp.asarray([0.0, 0.0, 0.0, 12.0])
    p = np.asarray(t_test_pvalue(n1, n2, diff, within))
    assert not np.isnan(p).any()
    assert p[0] == 0.0 and p[1] == 1.0 and p[2] == 1.0  # df = 0: no evidence
    rng = np.random.default_rng(0)
    a, b = rng.normal(0.5, 1, 30), rng.normal(0, 1, 40)
    want = stats.ttest_ind(a, b, equal_var=True).pvalue
    ss = ((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()
    got = float(
        t_test_pvalue(
            jnp.float32(30), jnp.float32(40), jnp.float32(a.mean() - b.mean()), jnp.float32(ss)
        )
    )
    np.testing.assert_allclose(got, want, rtol=1e-3)


@settings(max_examples=20, deadline=None)
@given(seeds, st.sampled_from([4, 16, 64]))
def test_the_t_test_on_compacted_segments_gives_the_same_p_values(seed, size):
    """``accept_splits(test_size=)``: the p-values of the segments with a candidate, computed
    on them alone, equal the mask's (every segment's) to float32 rounding (XLA:CPU may
    evaluate the tail's functions in another kernel, 1 ulp apart), whether they fit in the
    compacted slots or overflow them (then every segment is tested); the decisions agree
    wherever a p-value is not within that rounding of its level."""
    from rljc_jax.splits import accept_splits

    rng = np.random.default_rng(seed)
    s = 64
    has = jnp.asarray(rng.random(s) < rng.uniform(0.02, 0.5))
    n_true = jnp.asarray(rng.integers(0, 40, s).astype(np.float32))
    n_false = jnp.asarray(rng.integers(0, 40, s).astype(np.float32))
    mean_diff = jnp.asarray(rng.normal(size=s).astype(np.float32))
    within = jnp.asarray(rng.uniform(0, 30, s).astype(np.float32))
    n_cand = jnp.asarray(rng.integers(1, 50, s).astype(np.int32))
    args = (has, n_true, n_false, mean_diff, within, n_cand, jnp.float32(0.05))
    gate = jax.jit(accept_splits, static_argnames=("bonferroni", "test_size"))
    want_p, want_accept = gate(*args, bonferroni=True)
    got_p, got_accept = gate(*args, bonferroni=True, test_size=size)
    np.testing.assert_allclose(np.asarray(got_p), np.asarray(want_p), rtol=2e-6, atol=1e-12)
    level = 0.05 / np.maximum(np.asarray(n_cand), 1)
    clear = np.abs(np.asarray(want_p) - level) > 1e-5 * level
    np.testing.assert_array_equal(np.asarray(got_accept)[clear], np.asarray(want_accept)[clear])
    assert np.all(np.asarray(got_p)[~np.asarray(has)] == 1.0)
