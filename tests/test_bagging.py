"""``rj.fit_bagged``: a forest of ``rj.fit`` trees on bootstraps, averaged."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from helpers import step_data, with_self_loops

import rljc_jax as rj
from rljc_jax.forest_fit import tree_samples

CONF = rj.RLJCConfig(min_leaf_size=3, alpha=0.2, bonferroni=False, max_leaves=256)


def test_each_tree_is_rj_fit_on_its_bootstrap_and_q_is_their_mean():
    """Tree ``b`` is ``rj.fit``'s tree on the bootstrap ``fit_forest`` draws for tree ``b``
    (same tests, same values), and the forest's Q is the mean of the trees' Q."""
    data = step_data()
    forest = rj.fit_bagged(data, CONF, 3, action_low=[0.0], action_high=[1.0])
    assert forest.growth == "fixed-point" and forest.n_trees == 3 and len(forest.history) == 3
    idx = np.asarray(tree_samples(jax.random.key(CONF.seed), 3, data.n, True))
    models = [rj.fit(data.take(idx[b]), CONF, action_low=[0.0], action_high=[1.0])
              for b in range(3)]  # fmt: skip
    for b, model in enumerate(models):
        tree = forest.tree(b)
        assert tree.n_leaves == model.n_leaves == forest.history[b].mean_leaves
        for f in ("kind", "index", "threshold", "true_child", "false_child"):
            np.testing.assert_array_equal(getattr(tree, f)[: tree.n_nodes],
                                          getattr(model.tree, f)[: tree.n_nodes])  # fmt: skip
        np.testing.assert_array_equal(forest.values[b, : tree.n_leaves], model.leaf_values)
    rng = np.random.default_rng(1)
    obs = rj.Percepts(real=rng.uniform(0, 1, (50, 2)).astype(np.float32))
    action = rng.uniform(0, 1, (50, 1)).astype(np.float32)
    want = np.mean([m.q(obs, action) for m in models], axis=0)
    np.testing.assert_allclose(forest.q(obs, action), want, rtol=1e-6, atol=1e-7)
    # the greedy action attains the forest's value
    best = forest.act(obs)
    np.testing.assert_allclose(forest.q(obs, best), forest.value(obs), rtol=1e-5, atol=1e-6)


def test_one_tree_without_bootstrap_is_rj_fit_and_the_seed_draws_the_bootstraps(tmp_path):
    data = step_data()
    one = rj.fit_bagged(data, CONF, 1, bootstrap=False, action_low=[0.0], action_high=[1.0])
    model = rj.fit(data, CONF, action_low=[0.0], action_high=[1.0])
    np.testing.assert_array_equal(one.values[0, : model.n_leaves], model.leaf_values)
    assert one.n_leaves == model.n_leaves
    a = rj.fit_bagged(data, CONF, 2, action_low=[0.0], action_high=[1.0])
    b = rj.fit_bagged(data, CONF, 2, action_low=[0.0], action_high=[1.0])
    c = rj.fit_bagged(data, CONF.replace(seed=5), 2, action_low=[0.0], action_high=[1.0])
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.array_equal(a.values, c.values)
    # trees fitted in threads: the same forest, whatever the number of workers
    one_by_one = rj.fit_bagged(data, CONF, 3, action_low=[0.0], action_high=[1.0], workers=1)
    threaded = rj.fit_bagged(data, CONF, 3, action_low=[0.0], action_high=[1.0], workers=3)
    np.testing.assert_array_equal(one_by_one.values, threaded.values)
    for f in ("kind", "index", "threshold", "true_child", "false_child"):
        np.testing.assert_array_equal(one_by_one.arrays[f], threaded.arrays[f])
    path = tmp_path / "bagged.npz"
    a.save(path)
    back = rj.load(path)
    assert isinstance(back, rj.RLJCForest) and back.growth == "fixed-point"
    np.testing.assert_array_equal(back.values, a.values)


def test_bad_input_is_one_line_errors():
    data = step_data()
    with pytest.raises(ValueError, match="n_trees must be an int >= 1"):
        rj.fit_bagged(data, CONF, 0)
    with pytest.raises(ValueError, match="workers must be an int >= 1"):
        rj.fit_bagged(data, CONF, 2, workers=0)
    for bad_fraction in (0.0, 1.5, True):
        with pytest.raises(ValueError, match="subsample must be a fraction"):
            rj.fit_bagged(data, CONF, 2, subsample=bad_fraction)
    with pytest.raises(TypeError, match="RLJCConfig"):
        rj.fit_bagged(data, {"alpha": 0.1}, 2)
    bad = rj.Transitions(data.obs, data.action, np.full(data.n, np.nan, np.float32),
                         data.next_obs, data.done)  # fmt: skip
    with pytest.raises(ValueError, match="NaN|finite"):
        rj.fit_bagged(bad, CONF, 2)


def test_the_experiments_fit_it_for_forest_growth_fixed_point(capsys):
    """``rljc train`` / ``rljc compare``'s forest is ``fit_bagged`` with ``--forest-growth
    fixed-point``, its gate from ``--forest-alpha`` and ``--forest-min-leaf``; one progress
    line per tree."""
    from rljc_jax.experiments import refine
    from rljc_jax.experiments.config import TrainConfig

    rng = np.random.default_rng(0)
    n = 300
    pos = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    heading = rng.uniform(0, 360, (n, 1)).astype(np.float32)
    reward = (pos[:, 0] > 0.5).astype(np.float32)
    data = rj.Transitions(rj.Percepts(real=pos), heading, reward, rj.Percepts(real=pos),
                          np.ones(n, bool))  # fmt: skip
    cfg = TrainConfig(forest_growth="fixed-point", forest_trees=2, forest_min_leaf=7,
                      forest_alpha=0.3)  # fmt: skip
    forest = refine.fit_forest(cfg, data, label="t")
    assert isinstance(forest, rj.RLJCForest) and forest.growth == "fixed-point"
    assert forest.config.min_leaf_size == 7 and forest.config.alpha == 0.3
    assert capsys.readouterr().out.count("t: tree ") == 2
    with pytest.raises(ValueError, match="forest_growth"):
        TrainConfig(forest_growth="grown")
    with pytest.raises(ValueError, match="best cuts"):
        TrainConfig(forest_growth="fixed-point", forest_cuts="random")
    with pytest.raises(ValueError, match="forest_min_leaf"):
        TrainConfig(forest_min_leaf=0)
    assert refine.forest_config(TrainConfig(forest_growth="fixed-point")).min_leaf_size == 5
    assert refine.forest_config(TrainConfig()).min_leaf_size == 2
    assert rj.BAGGED_CONFIG == rj.FOREST_CONFIG.replace(min_leaf_size=5)


def test_word_percepts_trees_equal_rj_fit_though_shapes_are_the_databases():
    """With visual words each tree learns from rows of the one prepared database (its word
    rows as wide as the widest of all, its vocabulary the whole one): the trees still equal
    ``rj.fit`` on the bootstrap, which trims both to what the bootstrap holds."""
    rng = np.random.default_rng(3)
    n, k, vocab = 240, 6, 12
    pos = rng.uniform(0, 1, n)
    nxt = np.clip(pos + rng.normal(0, 0.1, n), 0, 1)

    def words(x):  # word w present where x is near w / vocab, plus noise words
        ids = np.full((x.shape[0], k), -1, np.int32)
        ids[:, 0] = np.minimum((x * vocab).astype(np.int32), vocab - 1)
        extra = rng.integers(0, vocab, (x.shape[0], k - 1))
        keep = rng.uniform(0, 1, (x.shape[0], k - 1)) < 0.3
        ids[:, 1:] = np.where(keep, extra, -1)
        return ids

    bits, next_bits = words(pos), words(nxt)
    idx = np.asarray(tree_samples(jax.random.key(CONF.seed), 3, n, True))
    r = int(np.setdiff1d(np.arange(n), idx[0])[0])  # a row the first bootstrap misses
    bits[r] = next_bits[r] = np.arange(k, dtype=np.int32) + vocab  # the widest, largest ids
    action = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    reward = ((nxt > 0.8) * 10.0 + rng.normal(0, 0.5, n) * (action[:, 0] > 0.5)).astype(np.float32)
    data = rj.Transitions(rj.Percepts(bits=bits), action, reward, rj.Percepts(bits=next_bits),
                          nxt > 0.95)  # fmt: skip
    forest = rj.fit_bagged(data, CONF, 3, action_low=[0.0], action_high=[1.0])
    for b in range(3):
        model = rj.fit(data.take(idx[b]), CONF, action_low=[0.0], action_high=[1.0])
        tree = forest.tree(b)
        assert tree.n_leaves == model.n_leaves > 1
        for f in ("kind", "index", "threshold", "true_child", "false_child"):
            np.testing.assert_array_equal(getattr(tree, f)[: tree.n_nodes],
                                          getattr(model.tree, f)[: tree.n_nodes])  # fmt: skip
        np.testing.assert_array_equal(forest.values[b, : tree.n_leaves], model.leaf_values)


def test_subsamples_hold_each_interaction_at_most_once():
    """``subsample=f``: each tree is ``rj.fit`` on ``round(f n)`` distinct interactions."""
    from rljc_jax.bagging import _subsamples

    data = step_data()
    forest = rj.fit_bagged(data, CONF, 2, subsample=0.5, action_low=[0.0], action_high=[1.0])
    assert not forest.bootstrap
    idx = _subsamples(jax.random.key(CONF.seed), 2, data.n, 0.5)
    assert idx.shape == (2, round(0.5 * data.n))
    assert all(len(np.unique(row)) == row.size for row in idx) and not np.array_equal(*idx)
    for b in range(2):
        model = rj.fit(data.take(idx[b]), CONF, action_low=[0.0], action_high=[1.0])
        np.testing.assert_array_equal(forest.values[b, : model.n_leaves], model.leaf_values)


def test_staying_self_loops_are_terminal_moves_of_the_stay_return(tmp_path):
    """``self_loops="stay"``: each tree is ``rj.fit`` on its bootstrap of the database whose
    non-terminal self-loops are terminal with the reward ``r / (1 - gamma)``; terminal
    self-loops keep ``r``; the setting is saved with the forest."""
    data, loop = with_self_loops(step_data())
    rng = np.random.default_rng(2)
    reward = np.where(loop, rng.uniform(-0.5, 0.5, data.n), data.reward).astype(np.float32)
    done = data.done | (loop & (np.arange(data.n) % 8 == 0))
    data = rj.Transitions(data.obs, data.action, reward, data.next_obs, done)
    stays = loop & ~done
    assert stays.sum() > 10 and (loop & done).sum() > 5
    made = rj.Transitions(data.obs, data.action,
                          np.where(stays, reward / (1.0 - CONF.gamma), reward).astype(np.float32),
                          data.next_obs, done | stays)  # fmt: skip
    forest = rj.fit_bagged(data, CONF, 2, self_loops="stay", action_low=[0.0], action_high=[1.0])
    assert forest.self_loops == "stay"
    idx = np.asarray(tree_samples(jax.random.key(CONF.seed), 2, data.n, True))
    for b in range(2):
        model = rj.fit(made.take(idx[b]), CONF, action_low=[0.0], action_high=[1.0])
        tree = forest.tree(b)
        assert tree.n_leaves == model.n_leaves
        np.testing.assert_array_equal(tree.threshold[: tree.n_nodes],
                                      model.tree.threshold[: tree.n_nodes])  # fmt: skip
        np.testing.assert_allclose(forest.values[b, : tree.n_leaves], model.leaf_values,
                                   rtol=1e-6, atol=1e-6)  # fmt: skip
    plain = rj.fit_bagged(data, CONF, 2, action_low=[0.0], action_high=[1.0])
    assert plain.self_loops == "bootstrap"
    assert not np.allclose(plain.values, forest.values)
    forest.save(tmp_path / "f.npz")
    assert rj.load(tmp_path / "f.npz").self_loops == "stay"
    for bad in ("skip", "repeat"):
        with pytest.raises(ValueError, match="self_loops must be one of"):
            rj.fit_bagged(data, CONF, 2, self_loops=bad)
