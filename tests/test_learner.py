"""``rljc_jax.learner``'s compatible sets and incremental assignment against the NumPy oracle
(``rljc_jax.testing.reference``) and a fresh walk, on random small trees."""

import jax.numpy as jnp
import numpy as np
from helpers import SETTINGS, random_data, random_percepts, random_tree, seeds, splits
from hypothesis import assume, given
from hypothesis import strategies as st

from rljc_jax._prep import prepare
from rljc_jax.fqi import group_by_compatible_set
from rljc_jax.learner import Assignment, full_compatible, stacked_columns
from rljc_jax.testing import reference
from rljc_jax.tree import ACTION, BIT, REAL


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
