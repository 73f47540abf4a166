"""FQI + Extra-Trees (``rljc_jax.baselines``, the ``baselines`` extra): candidate actions, the
bag-of-words inputs, known answers on tiny problems, the jittable policy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rljc_jax as rj

pytest.importorskip("sklearn", reason='the baselines extra: pip install -e ".[baselines]"')

from rljc_jax.baselines import candidate_actions, fit_extra_trees  # noqa: E402
from rljc_jax.baselines.extra_trees import percept_features  # noqa: E402
from rljc_jax.words import word_bitmap  # noqa: E402


def test_candidate_actions():
    np.testing.assert_allclose(candidate_actions([0.0], [360.0], 4)[:, 0], [45, 135, 225, 315])
    c = candidate_actions([0.0, -1.0], [1.0, 1.0], 50, seed=3)
    assert c.shape == (50, 2) and np.all(c >= [0, -1]) and np.all(c <= [1, 1])
    np.testing.assert_array_equal(c, candidate_actions([0.0, -1.0], [1.0, 1.0], 50, seed=3))
    with pytest.raises(ValueError, match="n must be"):
        candidate_actions([0.0], [1.0], 0)


def test_bag_of_words_is_a_binary_matrix():
    bits = np.array([[3, 1, 1, -1], [-1, -1, -1, -1], [0, 7, 2, 9]], np.int32)  # 9: unseen
    (m,) = percept_features(rj.Percepts(bits=bits), vocab_size=8)
    dense = np.zeros((3, 8), np.float32)
    dense[0, [1, 3]] = 1
    dense[2, [0, 2, 7]] = 1
    np.testing.assert_array_equal(m.toarray(), dense)


def _chain(n=2000, seed=0):
    """x < 0.5: action > 0.5 moves to x' = 0.75 (reward 0); x >= 0.5: action > 0.5 exits
    with reward 1, else nothing. V(x >= 0.5) = 1, V(x < 0.5) = gamma."""
    rng = np.random.default_rng(seed)
    x = rng.random(n).astype(np.float32)
    a = rng.random(n).astype(np.float32)
    right = a > 0.5
    high = x >= 0.5
    nx = np.where(~high & right, 0.75, x).astype(np.float32)
    reward = (high & right).astype(np.float32)
    done = high & right
    return rj.Transitions(
        obs=rj.Percepts(real=x[:, None]), action=a[:, None], reward=reward,
        next_obs=rj.Percepts(real=nx[:, None]), done=done,
    )  # fmt: skip


def test_known_answer_on_a_two_step_chain():
    model = fit_extra_trees(_chain(), gamma=0.9, iterations=6, n_trees=20, action_low=[0.0],
                            action_high=[1.0], n_jobs=1)  # fmt: skip
    obs = rj.Percepts(real=np.array([[0.1], [0.3], [0.6], [0.9]], np.float32))
    np.testing.assert_allclose(model.value(obs), [0.9, 0.9, 1.0, 1.0], atol=0.05)
    assert np.all(model.act(obs)[:, 0] > 0.5)
    q = model.q(obs, np.full((4, 1), 0.2, np.float32))
    np.testing.assert_allclose(q[2:], [0.9, 0.9], atol=0.1)  # stay, then exit: gamma * 1
    assert model.n_leaves > 0 and model.nbytes > 0 and len(model.history) == 6


def test_policy_fn_under_jit_equals_act():
    model = fit_extra_trees(_chain(500), iterations=2, n_trees=5, action_low=[0.0],
                            action_high=[1.0], n_jobs=1, policy_actions=16)  # fmt: skip
    real = np.linspace(0, 1, 9, dtype=np.float32)[:, None]
    obs = rj.Percepts(real=real)
    pol = jax.jit(model.policy_fn())(None, jnp.asarray(real))
    np.testing.assert_array_equal(np.asarray(pol), model.act(obs))
    val = jax.jit(model.value_fn())(None, jnp.asarray(real))
    np.testing.assert_allclose(np.asarray(val), model.value(obs), rtol=1e-6)


def test_visual_words_as_inputs():
    rng = np.random.default_rng(1)
    n = 600
    word = rng.integers(0, 2, n)  # word 5 present or not decides the good action
    bits = np.where(word[:, None] == 1, [[5, 2, -1]], [[2, -1, -1]]).astype(np.int32)
    a = rng.random(n).astype(np.float32)
    reward = ((a > 0.5) == (word == 1)).astype(np.float32)
    data = rj.Transitions(obs=rj.Percepts(bits=bits), action=a[:, None], reward=reward,
                          next_obs=rj.Percepts(bits=bits), done=np.ones(n, bool))  # fmt: skip
    model = fit_extra_trees(data, iterations=1, n_trees=10, action_low=[0.0], action_high=[1.0],
                            n_jobs=1)  # fmt: skip
    rows = np.array([[5, 2, -1], [2, -1, -1]], np.int32)
    act = model.act(rj.Percepts(bits=rows))[:, 0]
    assert act[0] > 0.5 > act[1]
    # the jittable forms take the word bitmaps of a closed loop (sense.words) as well
    words = word_bitmap(jnp.asarray(rows), 64)
    for fn, want in ((model.policy_fn(), model.act(rj.Percepts(bits=rows))),
                     (model.value_fn(), model.value(rj.Percepts(bits=rows)))):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(jax.jit(fn)(words, None)), want)


def test_errors():
    data = _chain(100)
    with pytest.raises(ValueError, match="gamma"):
        fit_extra_trees(data, gamma=1.0)
    with pytest.raises(ValueError, match="iterations"):
        fit_extra_trees(data, iterations=0)
    model = fit_extra_trees(data, iterations=1, n_trees=2, n_jobs=1)
    with pytest.raises(ValueError, match="action must have shape"):
        model.q(rj.Percepts(real=np.zeros((2, 1), np.float32)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="components"):
        model.value(rj.Percepts(real=np.zeros((2, 3), np.float32)))
