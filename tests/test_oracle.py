"""The JAX kernels against the NumPy oracle (rljc_jax.testing.reference) on random small cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import A, random_data, random_percepts, random_tree
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from rljc_jax import RLJCConfig
from rljc_jax._prep import prepare
from rljc_jax.fqi import group_by_compatible_set
from rljc_jax.learner import Assignment, full_compatible, stacked_columns
from rljc_jax.rljc import RLJCLearner
from rljc_jax.splits import choose_splits
from rljc_jax.testing import reference
from rljc_jax.tree import ACTION, BIT, LEAF, REAL, assign_leaves, decision_path

seeds = st.integers(0, 2**31 - 1)
splits = st.integers(0, 14)
SETTINGS = settings(max_examples=25, deadline=None)


@SETTINGS
@given(seeds, splits)
def test_leaf_assignment_matches_pointer_walk(seed, n_splits):
    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    p = random_percepts(rng)
    action = rng.uniform(0, 1, (p.n, A)).astype(np.float32)
    got = assign_leaves(
        tree.as_arrays(), jnp.asarray(p.bits), jnp.asarray(p.real), jnp.asarray(action)
    )
    want = reference.assign_leaves(tree, p.bits, p.real, action)
    np.testing.assert_array_equal(np.asarray(got), want)
    # the decision path ends at the same leaf and only descends
    path = np.asarray(
        decision_path(
            tree.as_arrays(), jnp.asarray(p.bits), jnp.asarray(p.real), jnp.asarray(action), 16
        )
    )
    last = np.array([row[row >= 0][-1] for row in path])
    np.testing.assert_array_equal(tree.leaf_id[last], want)
    assert all(np.all(np.diff(row[row >= 0]) > 0) for row in path)


@SETTINGS
@given(seeds, splits)
def test_compatible_sets_match_depth_first_search(seed, n_splits):
    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    p = random_percepts(rng)
    rows = full_compatible(tree, jnp.asarray(p.bits), jnp.asarray(p.real), max_compat=2)
    group, table, n_groups = group_by_compatible_set(rows)
    n_groups, m = int(n_groups), rows.shape[1]
    want = reference.compatible_leaves(tree, p.bits, p.real)
    table = np.asarray(table)
    got = [sorted(x for x in table[g] if x < tree.leaf_capacity) for g in np.asarray(group)]
    assert got == want
    assert n_groups == len({tuple(w) for w in want})  # groups are exactly the distinct sets
    assert m >= max(len(w) for w in want)


def test_a_hash_collision_takes_the_exact_grouping():
    """Two different rows built to share the fast path's hash: ``group_fast`` flags it, and
    ``group_exact`` (what the fit folds with then) keeps them apart, numbering the groups as
    the fast path does when there is no collision."""
    from rljc_jax.fqi import group_exact, group_fast

    key = jax.random.key(7)
    w = np.asarray(jax.random.bits(key, (2, 2), jnp.uint32) | np.uint32(1))[0]
    base = np.array([[3, 5], [1, 2], [3, 5]], np.uint32)
    # the same weighted sum mod 2^32 (array arithmetic wraps without a warning)
    twin = base[0] + np.array([w[1], 0], np.uint32) - np.array([0, w[0]], np.uint32)
    rows = jnp.asarray(np.vstack([base, twin]).view(np.int32))
    *fast, collision = group_fast(rows, key)
    assert bool(collision)
    group, table, n_groups = group_exact(rows, key)
    g = np.asarray(group)
    assert int(n_groups) == 3 and g[0] == g[2] and len({g[0], g[1], g[3]}) == 3
    for got, want in zip(group_by_compatible_set(rows, key), (group, table, n_groups), strict=True):
        np.testing.assert_array_equal(got, want)
    clean = rows[:3]  # no collision: both paths give the same numbering
    *fast, collision = group_fast(clean, key)
    assert not bool(collision)
    for got, want in zip(fast, group_exact(clean, key), strict=True):
        np.testing.assert_array_equal(got, want)


def _fit_pieces(tree, data, config):
    prep, _ = prepare(data)
    r0 = np.zeros(tree.leaf_capacity, np.float32)
    learner = RLJCLearner(prep, config, tree, tree.full_low, tree.full_high)
    return prep, learner.evaluate(r0)


@SETTINGS
@given(seeds, splits, st.sampled_from([0.0, 0.5, 0.9]))
def test_fqi_fixed_point_and_residuals(seed, n_splits, gamma):
    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    data = random_data(rng)
    config = RLJCConfig(gamma=gamma, fqi_tol=1e-7, fqi_max_iter=5000)
    _, out = _fit_pieces(tree, data, config)
    r_ref, _ = reference.fqi(tree, data, gamma, 1e-9, 10000)
    np.testing.assert_allclose(np.asarray(out.values)[: tree.n_leaves], r_ref, atol=2e-5)
    np.testing.assert_array_equal(
        np.asarray(out.segment),
        reference.assign_leaves(tree, data.obs.bits, data.obs.real, data.action),
    )
    res_ref = reference.residuals(tree, data, r_ref, gamma)
    np.testing.assert_allclose(np.asarray(out.residual), res_ref, atol=5e-5)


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


@pytest.mark.parametrize("guess", ["too small", "too large"])
def test_a_step_with_a_wrong_fqi_size_guess_gives_the_exact_evaluation_and_choice(guess):
    """``RLJCLearner.step`` solves at the last iteration's FQI size and checks it against the
    fold's counts in its one transfer; a wrong guess is redone at the right size: the values,
    residuals and choice equal those of ``evaluate`` (which reads the counts first) and a
    separate search."""
    from rljc_jax.learner import read_choice, search_segments
    from rljc_jax.rljc import fqi_cap

    rng = np.random.default_rng(5)
    tree = random_tree(rng, 6)
    data = random_data(rng, n=3000)
    config = RLJCConfig(gamma=0.9, min_leaf_size=2)
    prep, _ = prepare(data)
    r0 = np.zeros(tree.leaf_capacity, np.float32)
    learner = RLJCLearner(prep, config, tree, tree.full_low, tree.full_high)
    want = learner.evaluate(r0)
    packed = search_segments(prep, config, learner.scalars, want.residual, want.segment,
                             tree.leaf_capacity, prep.action, learner.assignment.orders,
                             jnp.zeros((0,), jnp.float32))  # fmt: skip
    want_choice, _ = read_choice(packed, tree.leaf_capacity)
    right = learner.cap  # the first step's guess: the smallest size, right for this tree
    learner.cap = 2 if guess == "too small" else prep.n  # below the live groups / a size up
    assert want.n_groups > 2 and fqi_cap(want.n_groups, prep.n) < prep.n
    got, choice = learner.step(r0)
    np.testing.assert_array_equal(got.values, want.values)
    np.testing.assert_array_equal(got.residual, want.residual)
    assert (got.fqi_iterations, got.fqi_delta, got.n_groups) == (
        want.fqi_iterations, want.fqi_delta, want.n_groups)  # fmt: skip
    for name, value in want_choice.items():
        np.testing.assert_array_equal(choice[name], value, err_msg=name)
    assert learner.cap == right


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


def test_full_fit_matches_oracle_on_a_small_task():
    rng = np.random.default_rng(3)
    n = 120
    s = rng.integers(0, 4, n)
    a = np.round(rng.uniform(0, 1, (n, 1)), 3).astype(np.float32)
    s2 = np.clip(np.where(a[:, 0] < 0.5, s - 1, s + 1), 0, 4)
    done = s2 == 4
    bits = np.where(np.arange(5)[None] == s[:, None], np.arange(5)[None], -1).astype(np.int32)
    bits2 = np.where(np.arange(5)[None] == s2[:, None], np.arange(5)[None], -1).astype(np.int32)
    from rljc_jax import Percepts, Transitions, fit

    data = Transitions(Percepts(bits=bits), a, done.astype(np.float32), Percepts(bits=bits2), done)
    config = RLJCConfig(min_leaf_size=3)
    model = fit(data, config, [0.0], [1.0])
    ref = reference.fit(data, config, [0.0], [1.0])
    # Equal-score candidates (e.g. "word 0 present" and "word 1 present" in a class holding
    # exactly states 0 and 1) may be broken differently by float32 rounding, so compare the
    # learned functions, not the node labels.
    assert model.n_leaves == ref.n_leaves
    assert model.n_action_tests == ref.tree.n_tests((ACTION,))
    q_ref = ref.values[reference.assign_leaves(ref.tree, bits, None, a)]
    np.testing.assert_allclose(model.q(data.obs, a), q_ref, atol=1e-4)
    live = ~done  # a terminal percept (state 4) is never bootstrapped: its value is arbitrary
    np.testing.assert_allclose(
        model.value(data.next_obs)[live], ref.value(data.next_obs)[live], atol=1e-4
    )
    np.testing.assert_allclose(np.sort(model.leaf_values), np.sort(ref.values), atol=1e-4)


@SETTINGS
@given(seeds, splits, st.integers(1, 6), st.sampled_from([4, 16, 32]))
def test_incremental_assignment_equals_recomputation(seed, n_splits, n_new, width):
    """The fit updates leaves and compatible sets split by split; they must equal a fresh walk.
    Rows of width 4 and 16 are refined into 8 and 32 slots by packing (``tree.COMPACT_WIDTH``),
    of 32 into 64 by a sort."""
    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    data = random_data(rng)
    prep, _ = prepare(data)
    columns = stacked_columns(prep.real, prep.action, True, True)
    state = Assignment.compute(prep, tree, prep.action, width, columns)
    split_node = np.full(tree.leaf_capacity, -1, np.int32)
    new_leaf = np.zeros(tree.leaf_capacity, np.int32)
    # ascending leaf ids, as learner.grow splits them: new ids then grow with the split leaf's
    for leaf in np.sort(rng.choice(tree.n_leaves, size=min(n_new, tree.n_leaves), replace=False)):
        kind = int(rng.choice([BIT, REAL, ACTION]))
        node = tree.node_of_leaf[leaf]
        index = int(rng.integers(12)) if kind == BIT else int(rng.integers(2))
        _, new = tree.split(int(leaf), kind, index, float(rng.uniform(0.1, 0.9)))
        split_node[leaf], new_leaf[leaf] = node, new
    values = jnp.arange(tree.leaf_capacity, dtype=jnp.float32)
    got, warm = state.refine(prep, tree, prep.action, columns, split_node, new_leaf, values)
    want = Assignment.compute(prep, tree, prep.action, got.rows.shape[1], columns)
    assume(not bool(got.overflow))  # a set outgrew the rows: the fit would widen them
    # the false children start from their parent's value, every other leaf keeps its own
    expect = np.arange(tree.leaf_capacity, dtype=np.float32)
    split = split_node >= 0
    expect[new_leaf[split]] = np.flatnonzero(split)
    np.testing.assert_array_equal(np.asarray(warm), expect)
    np.testing.assert_array_equal(np.asarray(got.leaf), np.asarray(want.leaf))
    cap = tree.leaf_capacity
    # the same sets, in the same (ascending) order, ids first: rows group exactly as fresh ones
    got_sets = [[x for x in row if x < cap] for row in np.asarray(got.rows)]
    want_sets = [[x for x in row if x < cap] for row in np.asarray(want.rows)]
    assert got_sets == want_sets
    rows = np.asarray(got.rows)
    assert all(list(row[: len(s)]) == s for row, s in zip(rows, got_sets, strict=True))
    # the split search's orders, kept without sorting, equal a fresh sort
    np.testing.assert_array_equal(np.asarray(got.orders), np.asarray(want.orders))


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


def test_t_test_tail_is_scipys_at_every_segment_size():
    """The t-test's tail (``_special.t_two_sided``, not jax's float32 ``betainc``, which drifts
    up to 26x and below zero past 1e4 degrees of freedom) against scipy's, p above 1e-30:
    within 1e-3 up to 1e4 degrees of freedom, within 10 % beyond (the continued fraction's
    float32 limit there, measured at most 5.6 %); always in [0, 1]; exact at t = 0 and inf."""
    from scipy import stats

    from rljc_jax._special import t_two_sided

    rng = np.random.default_rng(0)
    df = np.exp(rng.uniform(0.0, np.log(2e6), 20_000)).round().astype(np.float32)
    t2 = np.exp(rng.uniform(np.log(1e-6), np.log(1e3), df.size)).astype(np.float32)
    got = np.asarray(t_two_sided(df, t2), np.float64)
    want = 2.0 * stats.t.sf(np.sqrt(t2.astype(np.float64)), df.astype(np.float64))
    assert ((got >= 0.0) & (got <= 1.0)).all()
    normal = want > 1e-30  # float32's range (smaller ones may round to 0)
    rel = np.abs(got - want)[normal] / want[normal]
    assert rel[df[normal] <= 1e4].max() < 1e-3
    assert rel.max() < 0.1
    edge = np.asarray(t_two_sided(jnp.float32([5.0, 5.0, 1e6]), jnp.float32([0.0, np.inf, 0.0])))
    np.testing.assert_array_equal(edge, [1.0, 0.0, 1.0])


def test_the_masked_tail_gives_the_unmasked_values_where_used():
    """``t_two_sided(df, t2, use, otherwise)`` (the split search's form: the loop runs only for
    the tested segments) gives the unmasked tail bit for bit where ``use``, and ``otherwise``
    elsewhere; ``t_test_pvalue``'s ``mask`` gives p = 1 outside it, the same p inside."""
    from rljc_jax._special import t_two_sided
    from rljc_jax.splits import t_test_pvalue

    rng = np.random.default_rng(1)
    df = np.exp(rng.uniform(0.0, np.log(1e5), 4096)).round().astype(np.float32)
    t2 = np.exp(rng.uniform(np.log(1e-4), np.log(50.0), df.size)).astype(np.float32)
    use = rng.uniform(size=df.size) < 0.3
    other = rng.uniform(size=df.size).astype(np.float32)
    full = np.asarray(t_two_sided(df, t2))
    got = np.asarray(t_two_sided(df, t2, jnp.asarray(use), jnp.asarray(other)))
    np.testing.assert_array_equal(got[use], full[use])
    np.testing.assert_array_equal(got[~use], other[~use])
    n1 = rng.integers(1, 50, df.size).astype(np.float32)
    n2 = rng.integers(1, 50, df.size).astype(np.float32)
    diff = rng.normal(size=df.size).astype(np.float32)
    within = (rng.uniform(size=df.size) * (n1 + n2)).astype(np.float32)
    within[::7] = 0.0  # the exact decisions of zero variance
    p = np.asarray(t_test_pvalue(n1, n2, diff, within))
    masked = np.asarray(t_test_pvalue(n1, n2, diff, within, mask=jnp.asarray(use)))
    np.testing.assert_array_equal(masked[use], p[use])
    assert (masked[~use] == 1.0).all()


@settings(max_examples=40, deadline=None)
@given(seeds, st.sampled_from([1, 2, 16, 17, 100, 128, 129, 2048, 10_000, 16_384, 16_385]),
       st.sampled_from([1, 2, 9]))  # fmt: skip
def test_count_cumsum_is_cumsum(seed, n, top):
    """``_scan.count_cumsum`` (triangular matrix products, exact in float32) equals
    ``np.cumsum`` for counts, at every form's sizes (and their edges), alone and vmapped."""
    from rljc_jax._scan import count_cumsum

    rng = np.random.default_rng(seed)
    x = rng.integers(0, top + 1, n).astype(np.int32)
    total = int(x.sum()) + 1
    want = np.cumsum(x)
    got = np.asarray(jax.jit(count_cumsum, static_argnums=1)(jnp.asarray(x), total))
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, want)
    pair = jnp.asarray(np.stack([x, x[::-1]]))
    both = np.asarray(jax.jit(jax.vmap(lambda v: count_cumsum(v, total)))(pair))
    np.testing.assert_array_equal(both, np.stack([want, np.cumsum(x[::-1])]))


def test_count_cumsum_keeps_cumsum_past_float32s_integers():
    """A total of 2**24 or more (float32 no longer holds every integer) takes ``jnp.cumsum``."""
    from rljc_jax._scan import count_cumsum

    x = np.full(1000, 2**15 + 1, np.int32)  # odd partial sums up to 3.3e7 > 2**24
    got = np.asarray(count_cumsum(jnp.asarray(x), int(x.sum())))
    np.testing.assert_array_equal(got, np.cumsum(x))
    # the matrix form (a total claimed under 2**24) would round them: the guard matters
    wrong = np.asarray(count_cumsum(jnp.asarray(x), 2**24 - 1))
    assert not np.array_equal(wrong, np.cumsum(x))


def test_a_collision_in_the_fit_folds_again_exactly(monkeypatch):
    """The learner's evaluation when the fast grouping reports a collision: it folds again with
    the exact path and gets the evaluation it gets without one (the groups are numbered
    alike). ``calls`` proves that the patched fast path is the one the fit traced."""
    import rljc_jax.fqi as fqi_lib

    rng = np.random.default_rng(3)
    tree = random_tree(rng, 4)
    data = random_data(rng)
    config = RLJCConfig(gamma=0.9, min_leaf_size=1)
    _, plain = _fit_pieces(tree, data, config)
    fast, calls = fqi_lib.group_fast, []

    def colliding(rows, key):
        calls.append(1)
        *out, _ = fast(rows, key)
        return (*out, jnp.asarray(True))  # as if two different sets shared a hash

    monkeypatch.setattr(fqi_lib, "group_fast", colliding)
    jax.clear_caches()  # the fold traces afresh, through the patched fast path
    try:
        _, again = _fit_pieces(tree, data, config)
    finally:
        monkeypatch.undo()
        jax.clear_caches()  # no later test gets the patched trace
    assert calls
    for name in ("values", "residual", "segment"):
        np.testing.assert_array_equal(getattr(again, name), getattr(plain, name), err_msg=name)
    assert (again.n_groups, again.fqi_iterations) == (plain.n_groups, plain.fqi_iterations)


@SETTINGS
@given(seeds, st.integers(1, 100))
def test_word_bitmap_holds_exactly_the_words_of_the_vocabulary(seed, vocab):
    from rljc_jax.tree import word_bitmap

    rng = np.random.default_rng(seed)
    # any order, -1 padding, repeats, ids past the vocabulary
    bits = rng.integers(-1, vocab + 40, (9, 7)).astype(np.int32)
    bits[:, 1] = bits[:, 0]
    got = np.asarray(word_bitmap(jnp.asarray(bits), vocab))
    assert got.dtype == np.uint32 and got.shape == (9, -(-vocab // 32))
    for row, words in zip(bits, got, strict=True):
        present = {int(w) for w in row if 0 <= w < vocab}
        have = {32 * j + b for j, word in enumerate(words) for b in range(32) if word >> b & 1}
        assert have == present


@SETTINGS
@given(seeds, splits, st.integers(1, 6))
def test_walks_on_word_bitmaps_and_on_cut_stacks_equal_the_oracle(seed, n_splits, max_compat):
    """Every walk takes the percepts as id rows or as bitmaps alike; the compatible-set walk's
    stack is cut to ``max_compat``, and an overflowing set reads above it (then widened:
    the sets of the oracle)."""
    from rljc_jax.forest import forest_compatible
    from rljc_jax.tree import (
        best_compatible,
        compatible_leaves,
        compatible_width,
        stack_capacity,
        walk_stack,
        word_bitmap,
    )

    rng = np.random.default_rng(seed)
    tree = random_tree(rng, n_splits)
    p = random_percepts(rng)
    action = rng.uniform(0, 1, (p.n, A)).astype(np.float32)
    ta, real = tree.as_arrays(), jnp.asarray(p.real)
    words = word_bitmap(jnp.asarray(p.bits), 12)  # VOCAB
    np.testing.assert_array_equal(
        np.asarray(assign_leaves(ta, words, real, jnp.asarray(action))),
        reference.assign_leaves(tree, p.bits, p.real, action),
    )
    want = reference.compatible_leaves(tree, p.bits, p.real)
    sizes = np.array([len(w) for w in want])
    cap = stack_capacity(tree.depth())
    for bits in (jnp.asarray(p.bits), words):
        rows, counts = compatible_leaves(ta, bits, real, cap, max_compat)
        rows, counts = np.asarray(rows), np.asarray(counts)
        fits = sizes <= max_compat
        np.testing.assert_array_equal(counts[fits], sizes[fits])  # exact where it fits
        assert np.all(counts[~fits] > max_compat)  # an overflow is seen, even past the stack
        for i in np.flatnonzero(fits):
            assert rows[i, : sizes[i]].tolist() == want[i]
        frows, fcounts = forest_compatible(
            jax.tree.map(lambda x: x[None], ta), bits, real, stack_cap=cap, width=max_compat
        )
        np.testing.assert_array_equal(np.asarray(fcounts)[0][fits], sizes[fits])
        assert np.all(np.asarray(fcounts)[0][~fits] > max_compat)
        # the best compatible leaf, on the stack of the tree's width bound
        values = jnp.asarray(rng.normal(size=tree.leaf_capacity).astype(np.float32))
        width = compatible_width(tree.kind, tree.true_child, tree.false_child, tree.n_nodes)
        assert width >= sizes.max()
        v, leaf = best_compatible(ta, values, bits, real, walk_stack(tree.depth(), width))
        vals = np.asarray(values)
        np.testing.assert_array_equal(np.asarray(v), [vals[w].max() for w in want])
        assert all(int(l) in w for l, w in zip(np.asarray(leaf), want, strict=True))


def test_a_hand_made_model_testing_a_word_past_its_vocabulary_walks_it_right():
    """The policies' bitmaps cover every word the trees test, whatever ``vocab_size`` says."""
    import rljc_jax as rj
    from rljc_jax import Percepts
    from rljc_jax.tree import JointTree

    t = JointTree.root(np.zeros(1), np.ones(1), capacity=16)
    t.split(0, BIT, 40, 0.0)
    vals = np.zeros(t.leaf_capacity, np.float32)
    vals[0] = 1.0  # the leaf of percepts with word 40
    obs = Percepts(bits=np.array([[40, -1], [3, -1]], np.int32))
    low, high = np.zeros(1, np.float32), np.ones(1, np.float32)
    for vocab in (41, 12):
        m = rj.RLJCModel(t, vals, rj.RLJCConfig(), low, high, vocab, 0, True)
        np.testing.assert_array_equal(m.value(obs), [1.0, 0.0])
        np.testing.assert_array_equal(m.best_leaf(obs), [0, 1])


def test_host_bitmaps_and_the_root_shortcut_equal_the_kernels():
    """``tree.word_bitmap_host`` (a fit's database is prepared on the host) gives the
    device's ``word_bitmap`` of canonical rows, repeats, padding and ids outside the
    vocabulary included; and ``Assignment.compute`` on a root tree (no walk: every sample in
    leaf 0, every compatible set {0}) gives what the walks give."""
    from rljc_jax.tree import JointTree, canonical_bits_host, word_bitmap, word_bitmap_host

    rng = np.random.default_rng(3)
    ids = rng.integers(-1, 90, (200, 12)).astype(np.int32)  # -1 padding, repeats, >= 70
    rows = canonical_bits_host(ids)
    np.testing.assert_array_equal(word_bitmap_host(rows, 70), np.asarray(word_bitmap(ids, 70)))
    # rows in any order (no run per word: the in-place OR)
    np.testing.assert_array_equal(word_bitmap_host(ids, 70), np.asarray(word_bitmap(ids, 70)))
    data = random_data(rng)
    prep, _ = prepare(data)
    tree = JointTree.root(np.zeros(A, np.float32), np.ones(A, np.float32), capacity=64)
    a = Assignment.compute(prep, tree, prep.action, 4, None)
    ta = tree.as_arrays()
    np.testing.assert_array_equal(a.leaf, assign_leaves(ta, prep.bits, prep.real, prep.action))
    np.testing.assert_array_equal(a.rows, full_compatible(tree, prep.next_bits, prep.next_real, 4))


@SETTINGS
@given(seeds, splits)
def test_host_rows_packed_tree_and_quick_kernels_equal_their_plain_forms(seed, n_splits):
    """The fit's host preparation and transfers keep every value: ``_prep.unique_rows`` (one
    sort) gives the canonical rows of the rows without repeats; ``JointTree.packed`` +
    ``unpack_tree`` (one transfer) give ``as_arrays``' nine arrays bit for bit, the extra id
    arrays after them; and a ``quick_jit`` kernel (XLA:CPU's elemental emitters) gives what
    ``jax.jit`` gives."""
    from rljc_jax._jit import quick_jit
    from rljc_jax._prep import unique_rows
    from rljc_jax.tree import JointTree, canonical_bits_host, unpack_tree

    rng = np.random.default_rng(seed)
    ids = rng.integers(-1, 40, (50, int(rng.integers(1, 30)))).astype(np.int32)
    want = np.full_like(ids, -1)
    for i, row in enumerate(ids):  # each id once, in any order, -1 padding
        present = np.unique(row[row >= 0])
        want[i, : present.size] = present
    np.testing.assert_array_equal(unique_rows(ids), canonical_bits_host(want))
    np.testing.assert_array_equal(unique_rows(want), canonical_bits_host(want))  # no sort
    tree = random_tree(rng, n_splits)
    tree.threshold[: tree.n_nodes] = rng.normal(size=tree.n_nodes).astype(np.float32)
    extra = rng.integers(-1, 99, (2, tree.leaf_capacity)).astype(np.int32)
    buf = jax.device_put(tree.packed(*extra))
    got, rest = jax.jit(unpack_tree, static_argnums=(1, 2, 3))(buf, tree.capacity, A, 2)
    view = tree.as_arrays()
    for field in JointTree.ARRAY_FIELDS:
        x, y = getattr(got, field), getattr(view, field)
        assert x.dtype == y.dtype and x.shape == y.shape, field
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)
    np.testing.assert_array_equal(np.asarray(rest), extra)
    data = random_data(rng)
    prep, _ = prepare(data)
    args = (view, prep.bits, prep.real, prep.action)
    quick = quick_jit(assign_leaves.__wrapped__)
    np.testing.assert_array_equal(quick(*args), assign_leaves(*args))
