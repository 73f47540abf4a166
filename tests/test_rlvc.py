"""RLVC's incremental loop (refined leaf assignments, packed split search) against a
straightforward recomputation, and its Q table against value iteration per (class, action)."""

import itertools

import numpy as np
import pytest

from rljc_jax import Percepts, RLJCConfig, Transitions, _prep, fit_rlvc
from rljc_jax.learner import initial_capacity
from rljc_jax.rlvc import rlvc_fqi
from rljc_jax.splits import choose_splits
from rljc_jax.tree import JointTree
from rljc_jax.walks import assign_leaves

M = 3  # discrete actions


def _data(seed=0, n=1000, vocab=8, k=3):
    """Rewards that depend on a visual word, a real component and the action, plus noise."""
    rng = np.random.default_rng(seed)

    def percepts():
        bits = np.sort(rng.integers(-1, vocab, (n, k)), axis=1).astype(np.int32)
        bits[:, 1:][bits[:, 1:] == bits[:, :-1]] = -1
        real = np.round(rng.uniform(0, 1, (n, 1)), 2).astype(np.float32)  # ties on purpose
        return Percepts(bits=bits, real=real)

    obs, next_obs = percepts(), percepts()
    action = rng.integers(0, M, n).astype(np.int32)
    # each action rewards its own words and real intervals: a tree several levels deep
    features = np.stack(
        [(obs.bits == w).any(axis=1) for w in range(4)]
        + [obs.real[:, 0] < 0.3, obs.real[:, 0] < 0.7],
        axis=1,
    )
    weights = np.array([[1, 2, 0, 1, 2, 0], [0, 1, 2, 2, 0, 1], [2, 0, 1, 0, 1, 2]], np.float32)
    reward = (features * weights[action]).sum(axis=1) + rng.normal(0, 0.05, n)
    reward = reward.astype(np.float32)
    done = rng.uniform(size=n) < 0.6
    return Transitions(obs, action, reward, next_obs, done)


def _reference(data, n_actions, config, capacity):
    """RLVC recomputed from scratch every iteration: leaf assignment by descent for obs and
    next_obs, split search on all ``leaf_capacity * n_actions`` segments, t-test inside."""
    prep, host = _prep.prepare(data, discrete=True)
    empty = np.zeros((0,), np.float32)
    tree = JointTree.root(empty, empty, capacity=capacity)
    r = np.zeros((tree.leaf_capacity, n_actions), np.float32)
    r[0] = float(np.mean(host.reward))
    action = np.asarray(host.action)
    for k in itertools.count():
        ta = tree.as_arrays()
        leaf = assign_leaves(ta, prep.bits, prep.real, None)
        next_leaf = assign_leaves(ta, prep.next_bits, prep.next_real, None)
        r_dev, _, _, res, count = rlvc_fqi(
            leaf,
            action,
            next_leaf,
            prep.reward,
            prep.done,
            r,
            np.float32(config.gamma),
            np.float32(config.fqi_tol * prep.reward_scale),
            config.fqi_max_iter,
            n_actions=n_actions,
            n_leaves_cap=tree.leaf_capacity,
        )
        choice = choose_splits(
            res,
            np.asarray(leaf) * n_actions + action,
            prep.bits,
            prep.real,
            None,
            num_segments=tree.leaf_capacity * n_actions,
            vocab_size=prep.vocab_size,
            tau=config.tau,
            alpha=config.alpha,
            min_leaf_size=config.min_leaf_size,
            percept_splits=True,
            action_splits=False,
            bonferroni=config.bonferroni,
        )
        r = np.array(r_dev)
        decisions = []
        if k < config.max_iterations:
            decisions = _decide(choice, tree.n_leaves, n_actions, config.max_leaves - tree.n_leaves)
        for leaf_id, kind, index, threshold in decisions:
            _, new = tree.split(leaf_id, kind, index, threshold)
            if r.shape[0] < tree.leaf_capacity:
                pad = np.zeros((tree.leaf_capacity - r.shape[0], n_actions), np.float32)
                r = np.concatenate([r, pad])
            r[new] = r[leaf_id]
        if not decisions:
            return tree, r, np.asarray(count), k + 1


def _decide(choice, n_leaves, n_actions, room):
    """Per class: the accepted (class, action) segment with the largest score; the ``room``
    best classes when room limits them (ties: lower class id)."""
    size = n_leaves * n_actions
    accept = np.asarray(choice.accept)[:size].reshape(n_leaves, n_actions)
    score = np.where(accept, np.asarray(choice.score)[:size].reshape(n_leaves, n_actions), -np.inf)
    best = [(score[l].max(), l, int(np.argmax(score[l]))) for l in range(n_leaves)]
    best = [b for b in best if np.isfinite(b[0])]
    best = sorted(sorted(best, key=lambda b: (-b[0], b[1]))[:room], key=lambda b: b[1])
    kind, index = np.asarray(choice.kind), np.asarray(choice.index)
    threshold = np.asarray(choice.threshold)
    cells = [(l, l * n_actions + a) for _, l, a in best]
    return [(l, int(kind[s]), int(index[s]), float(threshold[s])) for l, s in cells]


def _value_iteration(leaf, action, next_leaf, reward, done, n_leaves, n_actions, gamma):
    """Q table by value iteration on the (class, action) cells, float64; NaN where no data."""
    cell = leaf * n_actions + action
    size = n_leaves * n_actions
    count = np.bincount(cell, minlength=size).reshape(n_leaves, n_actions)
    mean_r = np.bincount(cell, reward, size).reshape(n_leaves, n_actions) / np.maximum(count, 1)
    live = ~done
    q = np.zeros((n_leaves, n_actions))
    for _ in range(5000):
        v = np.where(count > 0, q, -np.inf).max(axis=1)
        v = np.where(np.isfinite(v), v, 0.0)
        boot = np.bincount(cell, live * v[next_leaf], size).reshape(n_leaves, n_actions)
        new = mean_r + gamma * boot / np.maximum(count, 1)
        if np.max(np.abs(new - q)) < 1e-12:
            break
        q = new
    return np.where(count > 0, new, np.nan)


@pytest.mark.parametrize(
    "capacity, max_leaves",
    [
        (None, 4096),  # the default capacity: every iteration refines the assignment
        # a small capacity (16 leaves of the 20 grown): it doubles while growing (the
        # assignment is recomputed); slow: a compilation of every kernel per capacity
        pytest.param(32, 4096, marks=pytest.mark.slow),
        (None, 3),  # room for 2 splits: best scores first
    ],
)
def test_incremental_rlvc_equals_recomputation(capacity, max_leaves):
    data = _data()
    config = RLJCConfig(gamma=0.5, min_leaf_size=5, max_iterations=20, max_leaves=max_leaves)
    model = fit_rlvc(data, M, config, capacity=capacity)
    start = capacity or initial_capacity(len(data.reward), config)
    tree, r, count, iterations = _reference(data, M, config, start)

    assert model.n_leaves > 3 or max_leaves == 3
    assert capacity is None or model.tree.capacity > capacity  # it doubled, some times
    assert model.n_leaves == tree.n_leaves
    assert len(model.history) == iterations
    n_nodes, n_leaves = tree.n_nodes, tree.n_leaves
    for name in ("kind", "index", "threshold", "true_child", "false_child", "leaf_id"):
        np.testing.assert_array_equal(
            getattr(model.tree, name)[:n_nodes], getattr(tree, name)[:n_nodes]
        )
    np.testing.assert_array_equal(model.tree.node_of_leaf[:n_leaves], tree.node_of_leaf[:n_leaves])
    np.testing.assert_array_equal(model.values[:n_leaves], r[:n_leaves])
    np.testing.assert_array_equal(model.counts[:n_leaves], count[:n_leaves])


def test_rlvc_q_table_is_value_iteration_per_cell():
    data = _data(seed=1)
    config = RLJCConfig(gamma=0.5, min_leaf_size=5, max_iterations=20)
    model = fit_rlvc(data, M, config)
    assert model.n_leaves > 3
    leaf = model.classes(data.obs)
    next_leaf = model.classes(data.next_obs)
    q = _value_iteration(
        leaf, data.action, next_leaf, data.reward, data.done, model.n_leaves, M, config.gamma
    )
    has = np.isfinite(q)
    np.testing.assert_array_equal(model.counts[: model.n_leaves] > 0, has)
    np.testing.assert_allclose(model.values[: model.n_leaves][has], q[has], atol=1e-4)
