"""Forests of joint trees: the stacked kernels against the NumPy oracle and brute force, the
device-side growth against ``JointTree.split``, and ``fit_forest``'s contract."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    CAPACITY,
    VOCAB,
    D,
    random_data,
    random_percepts,
    step_data,
    with_self_loops,
)
from hypothesis import given, settings
from hypothesis import strategies as st

import rljc_jax as rj
from rljc_jax import _prep, forest_fit
from rljc_jax.forest import (
    compatible_width,
    forest_compatible,
    forest_max,
    forest_q,
    line_width,
    max_over_plan,
    max_over_rows,
    max_plan,
)
from rljc_jax.learner import Decision, grow
from rljc_jax.testing import reference
from rljc_jax.tree import ACTION, BIT, REAL, JointTree, TreeArrays, stack_capacity
from rljc_jax.tree_growth import split_leaves
from rljc_jax.walks import assign_leaves

seeds = st.integers(0, 2**31 - 1)
SETTINGS = settings(max_examples=20, deadline=None)


def _tree(rng, n_splits: int, a: int) -> JointTree:
    tree = JointTree.root(np.zeros(a), np.ones(a), capacity=CAPACITY)
    for _ in range(n_splits):
        leaf = int(rng.integers(tree.n_leaves))
        kind = int(rng.choice([BIT, REAL, ACTION, ACTION]))
        if kind == BIT:
            tree.split(leaf, BIT, int(rng.integers(VOCAB)), 0.0)
        elif kind == REAL:
            t = float(np.round(rng.uniform(0.05, 0.95), 2))
            tree.split(leaf, REAL, int(rng.integers(D)), t)
        else:  # inside the leaf's action box, as the split search chooses (no empty box)
            i = int(rng.integers(a))
            lo, hi = tree.action_low[leaf, i], tree.action_high[leaf, i]
            t = np.float32(np.round(rng.uniform(lo, hi), 2))
            if lo < t < hi:
                tree.split(leaf, ACTION, i, float(t))
    return tree


def _forest(rng, n_trees: int, a: int, max_splits: int = 12):
    trees = [_tree(rng, int(rng.integers(0, max_splits)), a) for _ in range(n_trees)]
    values = rng.normal(0, 1, (n_trees, CAPACITY // 2)).astype(np.float32)
    stacked = TreeArrays(
        *(jnp.asarray(np.stack([getattr(t, k) for t in trees])) for k in JointTree.ARRAY_FIELDS)
    )
    return trees, values, stacked


def _statics(trees):
    """One static (stack, width) for every random forest (no recompilation per example): at
    most 12 splits, so depth <= 12 and compatible sets of at most 13 leaves."""
    bound = max(compatible_width(t.kind, t.true_child, t.false_child, t.n_nodes) for t in trees)
    assert bound <= 16 and max(t.depth() for t in trees) <= 14
    return stack_capacity(14), 16


def _oracle_q(trees, values, obs, action):
    per_tree = [
        values[b][reference.assign_leaves(t, obs.bits, obs.real, action)]
        for b, t in enumerate(trees)
    ]
    return np.mean(per_tree, axis=0)


@SETTINGS
@given(seeds, st.sampled_from([1, 3]), st.sampled_from([1, 2]))
def test_forest_q_is_the_mean_of_the_trees(seed, n_trees, a):
    rng = np.random.default_rng(seed)
    trees, values, stacked = _forest(rng, n_trees, a)
    obs = random_percepts(rng)
    action = np.round(rng.uniform(0, 1, (obs.n, a)), 2).astype(np.float32)
    got = forest_q(stacked, jnp.asarray(values), obs.bits, obs.real, jnp.asarray(action))
    np.testing.assert_allclose(np.asarray(got), _oracle_q(trees, values, obs, action), rtol=1e-6)


@SETTINGS
@given(seeds, st.sampled_from([1, 2, 4]))
def test_compatible_sets_in_action_order_within_the_width_bound(seed, n_trees):
    rng = np.random.default_rng(seed)
    trees, _, stacked = _forest(rng, n_trees, 1)
    cap, width = _statics(trees)
    obs = random_percepts(rng)
    rows, counts = forest_compatible(stacked, obs.bits, obs.real, stack_cap=cap, width=width)
    rows, counts = np.asarray(rows), np.asarray(counts)
    assert counts.max() <= width
    for b, t in enumerate(trees):
        want = reference.compatible_leaves(t, obs.bits, obs.real)
        for i, w in enumerate(want):
            got = rows[b, i, : counts[b, i]]
            assert sorted(got.tolist()) == sorted(w)
            assert np.all(np.diff(t.action_low[got, 0]) > 0)  # ascending along the action


@SETTINGS
@given(seeds, st.sampled_from([1, 2, 5]))
def test_one_dimensional_max_is_exact(seed, n_trees):
    """Against brute force: the forest's Q at every cell start (each tree's action bounds)."""
    rng = np.random.default_rng(seed)
    trees, values, stacked = _forest(rng, n_trees, 1)
    cap, width = _statics(trees)
    obs = random_percepts(rng)
    low, high = jnp.zeros(1), jnp.ones(1)
    v, act, overflow = forest_max(
        stacked, jnp.asarray(values), obs.bits, obs.real, low, high, stack_cap=cap, width=width
    )
    assert not bool(overflow)
    bounds = np.unique(np.concatenate([[0.0]] + [t.threshold[t.kind == ACTION] for t in trees]))
    n = obs.n
    grid = np.repeat(bounds[None, :], n, axis=0).reshape(-1, 1).astype(np.float32)
    m = len(bounds)
    rep = rj.Percepts(bits=np.repeat(obs.bits, m, 0), real=np.repeat(obs.real, m, 0))
    brute = _oracle_q(trees, values, rep, grid).reshape(n, len(bounds)).max(axis=1)
    np.testing.assert_allclose(np.asarray(v), brute, rtol=1e-5, atol=1e-6)
    # the greedy action attains the max
    at = _oracle_q(trees, values, obs, np.asarray(act))
    np.testing.assert_allclose(at, brute, rtol=1e-5, atol=1e-6)


@SETTINGS
@given(seeds, st.sampled_from([1, 3, 5]))
def test_the_planned_max_equals_the_max_over_rows(seed, n_trees):
    """``max_plan`` sorts a structure's bounds once; ``max_over_plan`` then gives the same
    value and action as ``max_over_rows`` for any values (brute force: the exact-max test)."""
    rng = np.random.default_rng(seed)
    trees, values, stacked = _forest(rng, n_trees, 1)
    cap, width = _statics(trees)
    obs = random_percepts(rng)
    rows, _ = forest_compatible(stacked, obs.bits, obs.real, stack_cap=cap, width=width)
    low, high = jnp.zeros(1), jnp.ones(1)
    plan = max_plan(stacked, rows)
    valid = np.asarray(rows) < stacked.node_of_leaf.shape[1]
    assert plan.src.shape[1] >= valid.sum(axis=(0, 2)).max()  # no percept's bound is cut
    assert plan.src.shape[1] <= rows.shape[0] * rows.shape[2]
    for k in range(2):  # two value sets on one plan
        v = jnp.asarray(values if k == 0 else rng.normal(size=values.shape).astype(np.float32))
        want_v, want_a = max_over_rows(stacked, v, rows, low, high)
        got_v, got_a = max_over_plan(v, plan, low, high)
        np.testing.assert_allclose(np.asarray(got_v), np.asarray(want_v), rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(got_a), np.asarray(want_a))


@SETTINGS
@given(seeds)
def test_one_tree_max_equals_the_single_tree_model(seed):
    rng = np.random.default_rng(seed)
    trees, values, stacked = _forest(rng, 1, 2)
    cap, width = _statics(trees)
    obs = random_percepts(rng)
    v, _, _ = forest_max(stacked, jnp.asarray(values), obs.bits, obs.real, jnp.zeros(2),
                         jnp.ones(2), stack_cap=cap, width=width)  # fmt: skip
    model = rj.RLJCModel(trees[0], values[0], rj.RLJCConfig(), np.zeros(2, np.float32),
                         np.ones(2, np.float32), VOCAB, D, True)  # fmt: skip
    np.testing.assert_allclose(np.asarray(v), model.value(obs), rtol=1e-6)


@pytest.mark.optimized  # compute-bound (tests/conftest.py)
@pytest.mark.parametrize(("per_tree", "sweeps", "mean_gap", "median_gap"),
                         [(1024, 0, 0.1, 0.01), (1, 0, 0.12, 0.01),
                          (4, 2, 0.02, 1e-6)])  # fmt: skip
def test_several_components_candidate_max_against_a_dense_grid(per_tree, sweeps, mean_gap,
                                                               median_gap):  # fmt: skip
    """The candidate max (a = 2) never exceeds the true max and comes close to it: on 30
    random forests of 3 trees (values of standard deviation 1, compatible sets of up to 16
    boxes), the mean shortfall against a 100 x 100 grid is, from box centres alone, 0.061 with
    every box a candidate, 0.061 with each tree's best 4, 0.083 with its best 1 (median
    0.002); after two sweeps of coordinate ascent 0.012 and 0.007 (median 0)."""
    gaps = []
    for seed in range(30):
        rng = np.random.default_rng(seed)
        trees, values, stacked = _forest(rng, 3, 2)
        cap, width = _statics(trees)
        obs = random_percepts(rng, 16)
        v, act, _ = forest_max(stacked, jnp.asarray(values), obs.bits, obs.real, jnp.zeros(2),
                               jnp.ones(2), stack_cap=cap, width=width, per_tree=per_tree,
                               sweeps=sweeps)  # fmt: skip
        g = (np.arange(100) + 0.5) / 100
        grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2).astype(np.float32)
        m = len(grid)
        rep = rj.Percepts(bits=np.repeat(obs.bits, m, 0), real=np.repeat(obs.real, m, 0))
        q = forest_q(stacked, jnp.asarray(values), rep.bits, rep.real,  # tested above
                     jnp.asarray(np.tile(grid, (obs.n, 1))))  # fmt: skip
        dense = np.asarray(q).reshape(obs.n, m).max(1)
        np.testing.assert_allclose(_oracle_q(trees, values, obs, np.asarray(act)), np.asarray(v),
                                   rtol=1e-5, atol=1e-6)  # fmt: skip
        assert np.all(np.asarray(v) <= dense + 1e-5)
        gaps.append(np.mean(dense - np.asarray(v)) / (values.std() + 1e-9))
    assert np.mean(gaps) < mean_gap and np.median(gaps) < median_gap


@SETTINGS
@given(seeds)
def test_line_width_bounds_the_boxes_on_any_line_and_the_compacted_ascent_is_unchanged(seed):
    """Along any axis-parallel line of the action box, no tree has more compatible boxes than
    ``line_width`` (brute count over random percepts, points and components); compacting each
    tree's boxes to that many before the ascent's sort changes neither the max nor the
    action."""
    rng = np.random.default_rng(seed)
    a = 3
    trees, values, stacked = _forest(rng, 3, a, max_splits=14)
    cap, width = stack_capacity(16), 32
    line = line_width(stacked, a, 16)
    obs = random_percepts(rng, 24)
    rows, counts = forest_compatible(stacked, obs.bits, obs.real, stack_cap=cap, width=width)
    assert int(jnp.max(counts)) <= width
    rows = np.asarray(rows)
    most = 0
    for b, t in enumerate(trees):
        for s_ in range(obs.n):
            leaves = rows[b, s_][rows[b, s_] < t.leaf_capacity]
            lo, hi = t.action_low[leaves], t.action_high[leaves]
            for c in rng.uniform(0, 1, (8, a)):
                for i in range(a):
                    other = np.arange(a) != i
                    on = np.all((lo[:, other] <= c[other]) & (c[other] < hi[:, other]), axis=1)
                    most = max(most, int(on.sum()))
    assert most <= line
    full = forest_max(stacked, jnp.asarray(values), obs.bits, obs.real, jnp.zeros(a),
                      jnp.ones(a), stack_cap=cap, width=width)  # fmt: skip
    compact = forest_max(stacked, jnp.asarray(values), obs.bits, obs.real, jnp.zeros(a),
                         jnp.ones(a), stack_cap=cap, width=width, line=line)  # fmt: skip
    np.testing.assert_array_equal(np.asarray(full[0]), np.asarray(compact[0]))
    np.testing.assert_array_equal(np.asarray(full[1]), np.asarray(compact[1]))


@SETTINGS
@given(seeds, st.sampled_from([1, 2]))
def test_split_leaves_on_the_device_equals_jointtree_split(seed, a):
    rng = np.random.default_rng(seed)
    tree = JointTree.root(np.zeros(a), np.ones(a) * 10, capacity=256)
    run = jax.jit(split_leaves)
    for _ in range(4):
        lc = tree.leaf_capacity
        split = (rng.random(lc) < 0.5) & (np.arange(lc) < tree.n_leaves)
        kind = rng.choice([BIT, REAL, ACTION], lc).astype(np.int32)
        index = rng.integers(0, a, lc).astype(np.int32)
        thr = rng.uniform(0, 10, lc).astype(np.float32)
        got, nn, nl, split_node, new_leaf = run(
            tree.as_arrays(), jnp.int32(tree.n_nodes), jnp.int32(tree.n_leaves), split, kind,
            index, thr,
        )  # fmt: skip
        want_node, want_leaf = grow(
            tree,
            [
                Decision(int(l), int(kind[l]), int(index[l]), float(thr[l]))
                for l in np.flatnonzero(split)
            ],  # fmt: skip
        )
        assert (int(nn), int(nl)) == (tree.n_nodes, tree.n_leaves)
        for f in JointTree.ARRAY_FIELDS:
            np.testing.assert_array_equal(np.asarray(getattr(got, f)), getattr(tree, f), f)
        np.testing.assert_array_equal(np.asarray(split_node), want_node)
        np.testing.assert_array_equal(np.asarray(new_leaf)[split], want_leaf[split])


# ------------------------------------------------------------------------------- fit_forest
CONF = rj.RLJCConfig(min_leaf_size=3, alpha=0.2, bonferroni=False, max_leaves=256)


def test_one_tree_without_bootstrap_is_fqi_with_rljc_regression_trees():
    """A forest of one tree on all the data equals the loop it stands for: grow a tree with
    ``rj.fit`` on fixed targets (terminal transitions: the targets are the rewards), then
    targets ``r + gamma V(s')`` from that tree, and again."""
    data = step_data()
    forest = rj.fit_forest(data, CONF, 1, iterations=3, bootstrap=False, regrow_every=1,
                           action_low=[0.0], action_high=[1.0])  # fmt: skip
    y = data.reward
    for _ in range(3):
        regression = rj.Transitions(data.obs, data.action, y.astype(np.float32), data.next_obs,
                                    np.ones(data.n, bool))  # fmt: skip
        model = rj.fit(regression, CONF, action_low=[0.0], action_high=[1.0])
        y = data.reward + CONF.gamma * (~data.done) * model.value(data.next_obs)
    tree = forest.tree(0)
    assert tree.n_leaves == model.n_leaves
    for f in ("kind", "index", "threshold", "true_child", "false_child"):
        np.testing.assert_array_equal(getattr(tree, f)[: tree.n_nodes],
                                      getattr(model.tree, f)[: tree.n_nodes])  # fmt: skip
    np.testing.assert_allclose(forest.values[0, : tree.n_leaves], model.leaf_values, rtol=1e-5,
                               atol=1e-6)  # fmt: skip


@pytest.mark.parametrize("max_leaves", [4, 256])
@settings(max_examples=3, deadline=None)
@given(seeds)
def test_one_growth_on_fixed_targets_equals_fit_on_words_real_and_actions(max_leaves, seed):
    """A growth searches only the classes its last round made (``forest_fit._round``); ``rj.fit``
    on terminal transitions searches every aliased class in every iteration. With visual
    words, real components, two action components and (``max_leaves=4``) the room cap, the
    trees agree. (The words scored by the single tree's full passes: the growth's histogram
    subtraction rounds its sums otherwise, which breaks this data's many exact ties, rewards
    of 0, another way; ``test_word_store.py`` tests it against the oracle.)"""
    mp = pytest.MonkeyPatch()
    mp.setattr(forest_fit, "SUBTRACT", False)
    try:
        _growth_equals_fit(max_leaves, seed)
    finally:
        mp.undo()


def _growth_equals_fit(max_leaves, seed):
    rng = np.random.default_rng(seed)
    data = random_data(rng, n=200)
    data = dataclasses.replace(data, done=np.ones(data.n, bool))
    conf = CONF.replace(min_leaf_size=2, alpha=0.5, max_leaves=max_leaves)
    box = dict(action_low=[0.0, 0.0], action_high=[1.0, 1.0])
    forest = rj.fit_forest(data, conf, 1, iterations=1, bootstrap=False, **box)
    model = rj.fit(data, conf, **box)
    tree = forest.tree(0)
    assert tree.n_leaves == model.n_leaves
    for f in ("kind", "index", "threshold", "true_child", "false_child"):
        np.testing.assert_array_equal(getattr(tree, f)[: tree.n_nodes],
                                      getattr(model.tree, f)[: tree.n_nodes])  # fmt: skip


def test_kept_structure_between_regrowths_is_fqi_on_that_structure():
    """``regrow_every=3``, 3 iterations: the tree grown on the rewards, then two FQI sweeps of
    its leaf values on that fixed structure (the loop written out with ``rj.fit``'s tree)."""
    data = step_data()
    forest = rj.fit_forest(data, CONF, 1, iterations=3, bootstrap=False, regrow_every=3,
                           action_low=[0.0], action_high=[1.0])  # fmt: skip
    regression = rj.Transitions(data.obs, data.action, data.reward, data.next_obs,
                                np.ones(data.n, bool))  # fmt: skip
    model = rj.fit(regression, CONF, action_low=[0.0], action_high=[1.0])
    tree = forest.tree(0)
    assert tree.n_leaves == model.n_leaves
    np.testing.assert_array_equal(tree.threshold[: tree.n_nodes],
                                  model.tree.threshold[: tree.n_nodes])  # fmt: skip
    leaf = np.asarray(assign_leaves(model.tree.as_arrays(), None, jnp.asarray(data.obs.real),
                                    jnp.asarray(data.action)))  # fmt: skip
    y = data.reward
    for _ in range(2):
        means = np.zeros_like(model.values)
        for i in range(model.n_leaves):  # the oracle: a loop over leaves
            means[i] = y[leaf == i].mean() if np.any(leaf == i) else 0.0
        model = dataclasses.replace(model, values=means.astype(np.float32))
        y = data.reward + CONF.gamma * (~data.done) * model.value(data.next_obs)
    means = np.array([y[leaf == i].mean() if np.any(leaf == i) else 0.0
                      for i in range(model.n_leaves)])  # fmt: skip
    np.testing.assert_allclose(forest.values[0, : tree.n_leaves], means, rtol=1e-5, atol=1e-5)
    assert [h.rounds > 0 for h in forest.history] == [True, False, False]


def test_a_warm_start_continues_the_fit_from_the_models_values():
    """``warm_start=`` a forest of ``K`` iterations (``K`` a multiple of ``regrow_every``):
    ``J`` more iterations are the last ``J`` of one fit of ``K + J`` (the same bootstraps, the
    re-growths on the same iterations), up to the order of the max's float sums."""
    data, kw = step_data(), dict(action_low=[0.0], action_high=[1.0], regrow_every=2)
    whole = rj.fit_forest(data, CONF, 3, iterations=4, **kw)
    first = rj.fit_forest(data, CONF, 3, iterations=2, **kw)
    warm = rj.fit_forest(data, CONF, 3, iterations=2, warm_start=first, **kw)
    np.testing.assert_array_equal(warm.tree_leaves, whole.tree_leaves)
    np.testing.assert_allclose(warm.values, whole.values, rtol=1e-5, atol=1e-5)
    assert [h.rounds > 0 for h in warm.history] == [True, False]
    assert np.isfinite(warm.history[0].value_change)
    cold = first  # the same iterations from the rewards
    assert not np.allclose(cold.values, warm.values)
    with pytest.raises(TypeError, match="warm_start"):
        rj.fit_forest(data, CONF, 3, warm_start=np.zeros(data.n))


def test_an_unknown_setting_in_a_forest_file_is_a_one_line_error(tmp_path):
    forest = rj.fit_forest(step_data(), CONF, 2, iterations=1, self_loops="stay")
    forest.save(tmp_path / "f.npz")
    assert rj.load(tmp_path / "f.npz").self_loops == "stay"
    with np.load(tmp_path / "f.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    np.savez(tmp_path / "g.npz", __meta__=np.array(json.dumps({**meta, "self_loops": "skip"})),
             **arrays)  # fmt: skip
    with pytest.raises(ValueError, match="corrupt metadata .self_loops 'skip'"):
        rj.load(tmp_path / "g.npz")


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 2**16))
def test_self_loops_are_the_interactions_whose_next_percept_is_their_percept(seed):
    data, loop = with_self_loops(random_data(np.random.default_rng(seed)))
    prep, _ = _prep.prepare(data)
    np.testing.assert_array_equal(np.asarray(_prep.self_loops(prep)), loop)
    words_only = rj.Transitions(rj.Percepts(bits=data.obs.bits), data.action, data.reward,
                                rj.Percepts(bits=data.next_obs.bits), data.done)  # fmt: skip
    got = np.asarray(_prep.self_loops(_prep.prepare(words_only)[0]))
    assert np.all(got[loop])  # the same words (other rows may share them by chance)


def test_self_loops_compare_rows_trimmed_to_other_widths():
    """The percepts hold at most two words, the next percepts up to four: the two are trimmed
    to different widths before they are compared."""
    bits = np.array([[3, 5, -1, -1], [1, -1, -1, -1], [2, -1, -1, -1]], np.int32)
    nxt = np.array([[5, 3, -1, -1], [1, 2, 3, 4], [-1, 2, -1, -1]], np.int32)
    data = rj.Transitions(rj.Percepts(bits=bits), np.zeros((3, 1), np.float32),
                          np.zeros(3, np.float32), rj.Percepts(bits=nxt),
                          np.zeros(3, bool))  # fmt: skip
    prep, _ = _prep.prepare(data)
    assert prep.bits.shape[1] != prep.next_bits.shape[1]
    np.testing.assert_array_equal(np.asarray(_prep.self_loops(prep)), [True, False, True])


def test_staying_self_loops_against_a_loop_over_leaves():
    """``self_loops="stay"`` with rewards on the self-loops and terminal self-loops among
    them: on a kept structure, the tree's values are FQI whose non-terminal self-loops take
    ``r / (1 - gamma)`` and whose terminal ones take ``r``; the oracle loops over the samples
    and the compatible leaves (one tree: the forest's max is the tree's)."""
    data, loop = with_self_loops(step_data())
    rng = np.random.default_rng(1)
    reward = np.where(loop, rng.uniform(-0.5, 0.5, data.n), data.reward).astype(np.float32)
    done = data.done | (loop & (np.arange(data.n) % 8 == 0))  # some self-loops end the episode
    data = rj.Transitions(data.obs, data.action, reward, data.next_obs, done)
    forest = rj.fit_forest(data, CONF, 1, iterations=4, bootstrap=False, regrow_every=4,
                           cuts="random", self_loops="stay", action_low=[0.0],
                           action_high=[1.0])  # fmt: skip
    assert forest.self_loops == "stay"
    stays = loop & ~done
    assert stays.sum() > 10 and (loop & done).sum() > 5
    tree = forest.tree(0)
    leaf = reference.assign_leaves(tree, None, data.obs.real, data.action)
    compat = reference.compatible_leaves(tree, None, data.next_obs.real)
    y = reward.astype(np.float64)
    for k in range(4):
        means = np.array([y[leaf == i].mean() if np.any(leaf == i) else 0.0
                          for i in range(tree.n_leaves)])  # fmt: skip
        if k < 3:
            v_next = np.array([max(means[i] for i in c) for c in compat])
            y = reward + CONF.gamma * (~done) * v_next
            y[stays] = reward[stays] / (1.0 - CONF.gamma)
    np.testing.assert_allclose(forest.values[0, : tree.n_leaves], means, rtol=1e-5, atol=1e-5)


def test_staying_self_loops_with_no_reward_are_terminal_moves_of_no_reward():
    """``self_loops="stay"`` values a move with ``s' = s`` as ``r / (1 - gamma)``: with
    ``r = 0``, exactly a terminal move of reward 0 (same trees, same values); the default
    bootstraps it, which differs."""
    data, loop = with_self_loops(step_data())
    kw = dict(iterations=6, regrow_every=3, action_low=[0.0], action_high=[1.0])
    stay = rj.fit_forest(data, CONF, 3, self_loops="stay", **kw)
    terminal = rj.Transitions(data.obs, data.action, data.reward, data.next_obs,
                              data.done | loop)  # fmt: skip
    want = rj.fit_forest(terminal, CONF, 3, **kw)
    np.testing.assert_array_equal(stay.tree_leaves, want.tree_leaves)
    np.testing.assert_array_equal(stay.values, want.values)
    assert stay.self_loops == "stay"
    assert not np.array_equal(rj.fit_forest(data, CONF, 3, **kw).values, stay.values)


def test_deterministic_under_the_seed_and_the_seed_matters(tmp_path):
    data = step_data()
    a = rj.fit_forest(data, CONF, 3, iterations=2)
    b = rj.fit_forest(data, CONF, 3, iterations=2)
    c = rj.fit_forest(data, CONF.__class__(**{**CONF.__dict__, "seed": 1}), 3, iterations=2)
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.array_equal(a.values, c.values)
    assert a.n_trees == 3 and a.n_leaves == a.tree_leaves.sum() > 3
    assert len(a.history) == 2 and a.history[1].iteration == 1
    path = tmp_path / "forest.npz"
    a.save(path)
    back = rj.load(path)
    assert isinstance(back, rj.RLJCForest)
    np.testing.assert_array_equal(back.values, a.values)
    np.testing.assert_array_equal(back.value(data.obs), a.value(data.obs))
    np.testing.assert_array_equal(back.act(data.obs), a.act(data.obs))
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError):
        rj.load(path)


def test_forest_policy_acts_inside_the_box_and_attains_its_value():
    data = step_data()
    f = rj.fit_forest(data, CONF, 4, iterations=3, action_low=[0.0], action_high=[1.0])
    act = f.act(data.obs)
    assert act.shape == (data.n, 1) and np.all((act >= 0) & (act <= 1))
    np.testing.assert_allclose(f.q(data.obs, act), f.value(data.obs), rtol=1e-5, atol=1e-6)
    v = jax.jit(f.value_fn())(None, jnp.asarray(data.obs.real))
    np.testing.assert_allclose(np.asarray(v), f.value(data.obs), rtol=1e-6)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_trees": 0}, "n_trees"),
        ({"iterations": 0}, "iterations"),
        ({"regrow_every": 0}, "regrow_every"),
        ({"cuts": "extra"}, "cuts"),
        ({"self_loops": "skip"}, "self_loops"),
    ],
)
def test_bad_arguments_are_one_line_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        rj.fit_forest(step_data(), CONF, **{"n_trees": 2, **kwargs})
    with pytest.raises(TypeError):
        rj.fit_forest(step_data(), {"gamma": 0.9})


def _steps(n: int, a: int, effect: float, noise: float) -> rj.Transitions:
    """Terminal interactions with reward ``[x > 0.5] + effect [a_0 > 0.5] + noise``; the action
    components after the first change nothing."""
    rng = np.random.default_rng(0)
    x = rng.uniform(size=(n, 1)).astype(np.float32)
    act = rng.uniform(size=(n, a)).astype(np.float32)
    r = (x[:, 0] > 0.5) + effect * (act[:, 0] > 0.5) + rng.normal(0, noise, n)
    obs = rj.Percepts(real=x)
    return rj.Transitions(obs, act, r.astype(np.float32), obs, np.ones(n, bool))


def test_the_stricter_action_gate_reaches_the_forest_trees():
    """A weak action effect: the forest's loose gate tests it, ``action_alpha = 1e-30`` never
    (the classes take percept tests instead). On all the data: a bootstrap's copies of one
    interaction can make two sides of zero variance, whose exact decision passes any gate."""
    data = _steps(1000, 1, effect=0.05, noise=0.1)
    kw = dict(iterations=1, bootstrap=False, action_low=[0.0], action_high=[1.0])
    loose = rj.fit_forest(data, CONF, 2, **kw)
    strict = rj.fit_forest(data, CONF.replace(action_alpha=1e-30), 2, **kw)
    assert np.any(loose.arrays["kind"] == ACTION)
    assert not np.any(strict.arrays["kind"] == ACTION) and np.any(strict.arrays["kind"] == REAL)


def test_random_cuts_fit_the_same_step_with_other_thresholds(tmp_path):
    """A noiseless step ``[x > 0.5]`` of the percept, grown to pure leaves: the best cut finds
    it in 2 classes; random cuts (one random point of each class's range per column, new
    points each round for a class not yet split) fit it exactly too, in more classes whose
    other thresholds are drawn, not chosen, and differ from one seed to the next."""
    data = _steps(400, 1, effect=0.0, noise=0.0)
    conf = CONF.replace(min_leaf_size=1, alpha=0.99)
    kw = dict(iterations=1, bootstrap=False, action_low=[0.0], action_high=[1.0])
    best = rj.fit_forest(data, conf, 1, **kw)
    models = [rj.fit_forest(data, conf.replace(seed=s), 1, cuts="random", **kw) for s in (0, 1)]
    assert best.tree(0).n_leaves == 2
    x = np.asarray(data.obs.real)
    below, above = np.max(x[x[:, 0] <= 0.5]), np.min(x[x[:, 0] > 0.5])
    thresholds = []
    for m in models:
        tree = m.tree(0)
        assert tree.n_leaves > 2 and m.cuts == "random"
        np.testing.assert_array_equal(m.q(data.obs, data.action), data.reward)  # pure leaves
        t = tree.threshold[: tree.n_nodes][tree.kind[: tree.n_nodes] == REAL]
        assert np.any((t > below) & (t <= above))  # the step's own cut is among them
        thresholds.append(np.sort(t))
    assert not np.array_equal(thresholds[0], thresholds[1])
    models[0].save(tmp_path / "random.npz")
    assert rj.load(tmp_path / "random.npz").cuts == "random"
