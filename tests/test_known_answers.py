"""Known-answer tests of the learning rules (bandit, chains, irrelevant actions, noise, RLVC)."""

import numpy as np
import pytest

from rljc_jax import Percepts, RLJCConfig, Transitions, fit, fit_rlvc
from rljc_jax.tree import ACTION, REAL

GAMMA = 0.9


def one_hot(state, n_states):
    ids = np.arange(n_states)[None, :]
    return np.where(ids == state[:, None], ids, -1).astype(np.int32)


def chain(n, rng, slip=0.0, discrete=False, n_states=10):
    """States 0..9, state 9 terminal (reward 1 on entering). Action < 0.5 moves left."""
    s = rng.integers(0, n_states - 1, n)
    a = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    right = a[:, 0] >= 0.5
    if slip:
        right = np.where(rng.uniform(size=n) < slip, ~right, right)
    s2 = np.clip(np.where(right, s + 1, s - 1), 0, n_states - 1)
    done = s2 == n_states - 1
    action = (a[:, 0] >= 0.5).astype(np.int32) if discrete else a
    return Transitions(
        Percepts(bits=one_hot(s, n_states)),
        action,
        done.astype(np.float32),
        Percepts(bits=one_hot(s2, n_states)),
        done,
    )


def test_one_state_bandit_finds_the_threshold():
    rng = np.random.default_rng(0)
    n = 3000
    a = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    r = (a[:, 0] < 0.3).astype(np.float32)
    obs = Percepts(real=np.zeros((n, 1), np.float32))
    model = fit(Transitions(obs, a, r, obs, np.ones(n, bool)), RLJCConfig(), [0.0], [1.0])
    assert model.n_leaves == 2 and model.n_action_tests == 1 and model.n_percept_tests == 0
    assert abs(float(model.tree.threshold[0]) - 0.3) < 2e-3
    assert int(model.tree.kind[0]) == ACTION
    q = model.q(Percepts(real=np.zeros((2, 1), np.float32)), np.array([[0.1], [0.9]]))
    np.testing.assert_allclose(q, [1.0, 0.0], atol=1e-6)
    act = model.act(Percepts(real=np.zeros((1, 1), np.float32)))
    assert 0.0 <= act[0, 0] < 0.3
    np.testing.assert_allclose(model.value(obs)[:3], 1.0)


def test_deterministic_chain_values_are_powers_of_gamma():
    model = fit(chain(4000, np.random.default_rng(1)), RLJCConfig(gamma=GAMMA), [0.0], [1.0])
    states = np.arange(9)
    v = model.value(Percepts(bits=one_hot(states, 10)))
    np.testing.assert_allclose(v, GAMMA ** (8 - states), atol=1e-4)
    act = model.act(Percepts(bits=one_hot(states, 10)))
    assert np.all(act[:, 0] >= 0.5)  # always move right
    assert model.history[-1].residual_variance < 1e-8
    assert model.history[-1].n_aliased == 0


def test_stochastic_chain_values():
    """Moves slip with probability 0.2: V(s) = max_a E[gamma V(s')]; solved by value iteration."""
    slip = 0.2
    model = fit(
        chain(20000, np.random.default_rng(2), slip=slip), RLJCConfig(gamma=GAMMA), [0.0], [1.0]
    )
    v_true = np.zeros(10)  # state 9 is terminal: value 0, reward 1 on entering it
    for _ in range(500):
        up = np.append(v_true[1:], 0.0)
        down = np.insert(v_true[:-1], 0, v_true[0])
        reward_up = (np.arange(10) == 8).astype(float)
        q_right = (1 - slip) * (reward_up + GAMMA * up * (np.arange(10) < 8)) + slip * GAMMA * down
        q_left = (1 - slip) * GAMMA * down + slip * (reward_up + GAMMA * up * (np.arange(10) < 8))
        v_true = np.append(np.maximum(q_right, q_left)[:9], 0.0)
    v = model.value(Percepts(bits=one_hot(np.arange(9), 10)))
    np.testing.assert_allclose(v, v_true[:9], atol=0.03)
    act = model.act(Percepts(bits=one_hot(np.arange(9), 10)))
    assert np.all(act[:, 0] >= 0.5)


def test_irrelevant_action_components_get_no_test():
    rng = np.random.default_rng(3)
    n = 4000
    a = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    r = (a[:, 1] > 0.2).astype(np.float32)  # only component 1 matters
    obs = Percepts(real=np.zeros((n, 1), np.float32))
    model = fit(
        Transitions(obs, a, r, obs, np.ones(n, bool)), RLJCConfig(), -np.ones(3), np.ones(3)
    )
    nodes = model.tree.n_nodes
    tested = model.tree.index[:nodes][model.tree.kind[:nodes] == ACTION]
    assert model.n_action_tests >= 1 and set(tested.tolist()) == {1}
    best = model.act(Percepts(real=np.zeros((1, 1), np.float32)))[0]
    assert best[1] > 0.2
    np.testing.assert_allclose(best[[0, 2]], 0.0, atol=1e-6)  # centre of untouched components


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pure_reward_noise_gives_no_split(seed):
    rng = np.random.default_rng(seed)
    n = 5000
    a = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    bits = rng.integers(-1, 50, (n, 6)).astype(np.int32)
    obs = Percepts(bits=bits, real=rng.uniform(size=(n, 2)).astype(np.float32))
    r = rng.normal(0, 1, n).astype(np.float32)
    model = fit(Transitions(obs, a, r, obs, np.ones(n, bool)), RLJCConfig(), [0, 0], [1, 1])
    assert model.n_leaves == 1
    np.testing.assert_allclose(model.leaf_values[0], r.mean(), atol=1e-5)


def test_without_bonferroni_noise_does_get_split():
    """Documents why the correction is on by default."""
    rng = np.random.default_rng(0)
    n = 5000
    a = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    obs = Percepts(bits=rng.integers(-1, 50, (n, 6)).astype(np.int32))
    r = rng.normal(0, 1, n).astype(np.float32)
    model = fit(
        Transitions(obs, a, r, obs, np.ones(n, bool)),
        RLJCConfig(bonferroni=False, max_iterations=5),
        [0, 0],
        [1, 1],
    )
    assert model.n_leaves > 1


def test_a_stricter_action_gate_keeps_percept_tests_and_drops_weak_action_tests():
    """``action_alpha`` raises the bar for action tests only: a weak action effect (t near 8)
    passes the paper's gate and not one of level 1e-30; the strong percept effect passes
    both."""
    rng = np.random.default_rng(0)
    n = 4000
    x = rng.uniform(size=(n, 1)).astype(np.float32)
    a = rng.uniform(size=(n, 1)).astype(np.float32)
    r = ((x[:, 0] > 0.5) + 0.05 * (a[:, 0] > 0.5) + rng.normal(0, 0.1, n)).astype(np.float32)
    obs = Percepts(real=x)
    data = Transitions(obs, a, r, obs, np.ones(n, bool))
    kinds = {}
    for name, config in (("paper", RLJCConfig()), ("strict", RLJCConfig(action_alpha=1e-30))):
        tree = fit(data, config, [0.0], [1.0]).tree
        kinds[name] = tree.kind[: tree.n_nodes]
    assert np.any(kinds["paper"] == ACTION) and np.any(kinds["paper"] == REAL)
    assert not np.any(kinds["strict"] == ACTION) and np.any(kinds["strict"] == REAL)


def test_a_failed_action_test_falls_back_to_the_best_percept_test():
    """Where the best test is an action test that fails the stricter gate, the class takes
    its best percept test instead: reward = 0.08 [a > 0.5] + 0.05 [x > 0.5] + noise (t near 8
    and 5). The paper's gate tests the action first; with ``action_alpha = 1e-30`` the root
    tests the percept (it would otherwise stay one class) and no class tests the action."""
    rng = np.random.default_rng(1)
    n = 4000
    x = rng.uniform(size=(n, 1)).astype(np.float32)
    a = rng.uniform(size=(n, 1)).astype(np.float32)
    r = (0.05 * (x[:, 0] > 0.5) + 0.08 * (a[:, 0] > 0.5) + rng.normal(0, 0.3, n)).astype(np.float32)
    obs = Percepts(real=x)
    data = Transitions(obs, a, r, obs, np.ones(n, bool))
    paper = fit(data, RLJCConfig(), [0.0], [1.0]).tree
    strict = fit(data, RLJCConfig(action_alpha=1e-30), [0.0], [1.0]).tree
    assert paper.kind[0] == ACTION
    assert strict.kind[0] == REAL and abs(strict.threshold[0] - 0.5) < 0.05
    assert not np.any(strict.kind[: strict.n_nodes] == ACTION)


def test_rlvc_on_the_discrete_chain():
    model = fit_rlvc(
        chain(4000, np.random.default_rng(4), discrete=True), 2, RLJCConfig(gamma=GAMMA)
    )
    states = np.arange(9)
    obs = Percepts(bits=one_hot(states, 10))
    np.testing.assert_allclose(model.value(obs), GAMMA ** (8 - states), atol=1e-4)
    np.testing.assert_array_equal(model.act(obs), np.ones(9))
    assert model.n_leaves == 9  # one class per non-terminal state: 9 x 2 values
    assert model.n_values == 18
    q = model.q(obs, np.zeros(9, np.int32))  # moving left
    np.testing.assert_allclose(q[1:], GAMMA ** (8 - states[1:] + 2), atol=1e-4)
