"""``rljc_jax.fqi``: the grouping by compatible set and the fixed point against the NumPy oracle
(``rljc_jax.testing.reference``), on random small trees."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import SETTINGS, random_data, random_tree, seeds, splits
from hypothesis import given
from hypothesis import strategies as st

from rljc_jax import RLJCConfig
from rljc_jax._prep import prepare
from rljc_jax.fqi import group_by_compatible_set
from rljc_jax.rljc import RLJCLearner
from rljc_jax.testing import reference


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
