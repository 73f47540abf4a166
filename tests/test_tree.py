"""``rljc_jax.tree``'s walks, bitmaps and packed transfers against the NumPy oracle
(``rljc_jax.testing.reference``) and their plain forms, on random small trees."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import SETTINGS, A, random_data, random_percepts, random_tree, seeds, splits
from hypothesis import given
from hypothesis import strategies as st

from rljc_jax._prep import prepare
from rljc_jax.learner import Assignment, full_compatible
from rljc_jax.testing import reference
from rljc_jax.walks import assign_leaves, decision_path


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
@given(seeds, st.integers(1, 100))
def test_word_bitmap_holds_exactly_the_words_of_the_vocabulary(seed, vocab):
    from rljc_jax.words import word_bitmap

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
    from rljc_jax.tree import compatible_width, stack_capacity, walk_stack
    from rljc_jax.walks import best_compatible, compatible_leaves
    from rljc_jax.words import word_bitmap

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


def test_host_bitmaps_and_the_root_shortcut_equal_the_kernels():
    """``words.word_bitmap_host`` (a fit's database is prepared on the host) gives the
    device's ``word_bitmap`` of canonical rows, repeats, padding and ids outside the
    vocabulary included; and ``Assignment.compute`` on a root tree (no walk: every sample in
    leaf 0, every compatible set {0}) gives what the walks give."""
    from rljc_jax.tree import JointTree
    from rljc_jax.words import canonical_bits_host, word_bitmap, word_bitmap_host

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
    from rljc_jax.tree import JointTree, unpack_tree
    from rljc_jax.words import canonical_bits_host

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
