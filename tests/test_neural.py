"""Neural fitted Q iteration and the batch actor-critic (``rljc_jax.baselines.neural``, optax):
known answers on a tiny two-step chain, the jittable policy, determinism, errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rljc_jax as rj
from rljc_jax.baselines import fit_actor_critic, fit_neural_fq, samples_needed


def _chain(n=2000, seed=0):
    """x < 0.5: action > 0.5 moves to x' = 0.75 (reward 0); x >= 0.5: action > 0.5 exits
    with reward 1, else nothing. V(x >= 0.5) = 1, V(x < 0.5) = gamma = 0.9."""
    rng = np.random.default_rng(seed)
    x = rng.random(n).astype(np.float32)
    a = rng.random(n).astype(np.float32)
    right, high = a > 0.5, x >= 0.5
    nx = np.where(~high & right, 0.75, x).astype(np.float32)
    done = high & right
    return rj.Transitions(
        obs=rj.Percepts(real=x[:, None]), action=a[:, None], reward=done.astype(np.float32),
        next_obs=rj.Percepts(real=nx[:, None]), done=done,
    )  # fmt: skip


OBS = rj.Percepts(real=np.array([[0.1], [0.3], [0.6], [0.9]], np.float32))
KW = dict(iterations=8, hidden=(32, 32), epochs=20, batch=128, learning_rate=3e-3,
          action_low=[0.0], action_high=[1.0])  # fmt: skip


def test_neural_fq_known_answer():
    model = fit_neural_fq(_chain(), n_samples=32, policy_samples=64, **KW)
    np.testing.assert_allclose(model.value(OBS), [0.9, 0.9, 1.0, 1.0], atol=0.08)
    assert np.all(model.act(OBS)[:, 0] > 0.5)
    q_stay = model.q(OBS, np.full((4, 1), 0.2, np.float32))
    np.testing.assert_allclose(q_stay[2:], [0.9, 0.9], atol=0.12)  # stay, then exit
    pol = jax.jit(model.policy_fn())(None, jnp.asarray(OBS.real))
    np.testing.assert_allclose(np.asarray(pol), model.act(OBS))
    assert model.n_parameters == (2 * 32 + 32) + (32 * 32 + 32) + (32 + 1)
    again = fit_neural_fq(_chain(), n_samples=32, policy_samples=64, **KW)
    np.testing.assert_array_equal(again.value(OBS), model.value(OBS))  # under the seed


def test_samples_needed_of_the_sampled_max():
    model = fit_neural_fq(_chain(), n_samples=32, policy_samples=64, **KW)
    needed, means = samples_needed(model, OBS.real, counts=(1, 2, 8, 64, 512))
    values = list(means.values())
    assert list(means) == [1, 2, 8, 64, 512] and values == sorted(values)  # nested draws
    assert needed in means and values[-1] - means[needed] <= 0.01 * abs(values[-1])
    assert all(values[-1] - means[k] > 0.01 * abs(values[-1]) for k in means if k < needed)
    np.testing.assert_allclose(values[-1], np.mean(model.value(OBS)), atol=0.02)


def test_actor_critic_known_answer():
    model = fit_actor_critic(_chain(), actor_steps=300, **KW)
    assert model.actor is not None
    act = model.act(OBS)[:, 0]
    assert np.all(act > 0.5) and np.all(act <= 1.0)
    np.testing.assert_allclose(model.value(OBS), [0.9, 0.9, 1.0, 1.0], atol=0.1)


def test_errors():
    data = _chain(100)
    with pytest.raises(ValueError, match="gamma"):
        fit_neural_fq(data, gamma=1.0)
    with pytest.raises(ValueError, match="iterations"):
        fit_actor_critic(data, iterations=0)
    bits = rj.Transitions(rj.Percepts(bits=np.zeros((4, 1), np.int32)), np.zeros((4, 1)),
                          np.zeros(4), rj.Percepts(bits=np.zeros((4, 1), np.int32)),
                          np.zeros(4, bool))  # fmt: skip
    with pytest.raises(ValueError, match="real percepts"):
        fit_neural_fq(bits)
