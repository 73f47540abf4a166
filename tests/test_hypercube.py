"""Issue 11's hypercube task: dynamics against a NumPy loop, the closed-form optimal value,
the reference policy, the evaluation."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rljc_jax.envs import hypercube as hc


def _numpy_step(x, a, noise_xy, params):
    """One move, written out per component (the oracle)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        ai = min(1.0, max(-1.0, float(a[i])))
        out[i] = min(1.0, max(0.0, x[i] + float(params.step) * ai + noise_xy[i]))
    done = all(abs(v - 0.5) < float(params.half_width) for v in out)
    return out, (1.0 if done else 0.0), done


@pytest.mark.parametrize("d", [1, 3, 8])
def test_step_matches_a_numpy_loop(d):
    params = hc.make_cube(d, step=0.2, noise=0.05)
    rng = np.random.default_rng(d)
    step = jax.jit(hc.step)
    for t in range(40):
        key = jax.random.PRNGKey(t)
        x = rng.uniform(0, 1, d).astype(np.float32)
        a = rng.uniform(-1.5, 1.5, d).astype(np.float32)  # clipped to [-1, 1]
        noise = np.asarray(0.05 * jax.random.normal(key, (d,), jnp.float32))
        nxt, r, done = step(key, jnp.asarray(x), jnp.asarray(a), params)
        e_nxt, e_r, e_done = _numpy_step(x, a, noise, params)
        np.testing.assert_allclose(np.asarray(nxt), e_nxt, atol=1e-6)
        assert float(r) == e_r and bool(done) == e_done


def test_goal_volume_is_the_same_in_every_dimension():
    for d in (1, 2, 4, 8):
        params = hc.make_cube(d, goal_volume=0.05)
        x = jax.random.uniform(jax.random.PRNGKey(d), (200_000, d))
        assert abs(float(jnp.mean(hc.in_goal(x, params))) - 0.05) < 0.003


def test_random_collection():
    params = hc.make_cube(4)
    t = hc.collect_random(jax.random.PRNGKey(0), params, 5000)
    assert t.pos.shape == (5000, 4) and t.action.shape == (5000, 4)
    assert not np.any(np.asarray(hc.in_goal(t.pos, params)))  # starts outside the goal
    np.testing.assert_array_equal(np.asarray(t.done), np.asarray(hc.in_goal(t.next_pos, params)))
    np.testing.assert_array_equal(np.asarray(t.reward), np.asarray(t.done, np.float32))
    assert 20 < int(np.sum(t.done)) < 1000  # random data reaches the goal
    a = np.asarray(t.action)
    assert a.min() >= -1 and a.max() <= 1


@pytest.mark.parametrize("d", [1, 2, 5])
def test_closed_form_value_is_attained_by_the_reference_and_bounds_every_policy(d):
    params = hc.make_cube(d, step=0.1, noise=0.0)
    starts = hc.sample_outside(jax.random.PRNGKey(1), params, 300)
    v = np.asarray(hc.optimal_value(starts, params))
    ref = hc.rollout(jax.random.PRNGKey(2), params, hc._reference_of(params), starts, 30)
    np.testing.assert_allclose(np.asarray(ref.discounted_return), v, rtol=1e-5)
    assert np.all(np.asarray(ref.success))
    for seed in range(3):  # no random policy does better than V*
        rnd = hc.rollout(jax.random.PRNGKey(10 + seed), params, hc.random_policy, starts, 30,
                         takes_key=True)  # fmt: skip
        assert np.all(np.asarray(rnd.discounted_return) <= v + 1e-6)


def test_evaluate_scores_the_reference_one_and_a_still_policy_below_random():
    params = hc.make_cube(3)
    ref = hc.evaluate(functools.partial(hc.reference_policy, params=params), params,
                      n_starts=300, horizon=40)  # fmt: skip
    assert abs(ref.score - 1.0) < 1e-6 and ref.success_rate == 1.0
    still = hc.evaluate(lambda x: jnp.zeros_like(x), params, n_starts=300, horizon=40)
    assert still.score < 0.0 and still.success_rate < 0.1  # noise drifts a few starts in
    assert still.J_random < still.J_reference


def test_bad_settings():
    with pytest.raises(ValueError, match="d must be"):
        hc.make_cube(0)
    with pytest.raises(ValueError, match="step"):
        hc.make_cube(2, step=0.0)
