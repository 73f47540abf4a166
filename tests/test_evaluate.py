"""evaluate(): normalized score 0 for random headings, 1 for the reference; caching."""

from __future__ import annotations

import math

import jax.numpy as jnp
import pytest

from rljc_jax.envs.maze import paper_maze, random_policy
from rljc_jax.envs.maze.evaluate import EvalResult, baselines, evaluate, failure_ends
from rljc_jax.envs.maze.ground_truth import fine_reference

pytestmark = pytest.mark.slow  # an experiment, a notebook or a full fit per test


def east(positions):
    return jnp.zeros(positions.shape[:1], jnp.float32)


def test_reference_scores_one_and_random_zero():
    ref = fine_reference(paper_maze())
    best = evaluate(ref.policy)
    print(
        f"reference: J {best.J:.3f}, success {best.success_rate:.3f}, steps {best.mean_steps:.2f}; "
        f"random: J {best.random.J:.3f}, success {best.random.success_rate:.3f}, "
        f"steps {best.random.mean_steps:.2f}"
    )
    assert isinstance(best, EvalResult) and best.n_starts == 1000 and best.horizon == 100
    assert best.score == pytest.approx(1.0, abs=1e-9)
    assert best.J == best.reference.J and best.success_rate >= 0.99
    assert 5 < best.mean_steps < 30
    rnd = evaluate(random_policy, policy_takes_key=True)
    assert rnd.score == pytest.approx(0.0, abs=1e-9)
    assert rnd.J < 0.3 * best.J and rnd.success_rate < 0.5
    assert rnd.mean_steps > best.mean_steps
    const = evaluate(east)
    assert const.score < 0.5 and const.J < best.J
    d = const.as_dict()
    assert set(d) >= {"J", "success_rate", "mean_steps", "score", "random", "reference"}


def test_baselines_are_cached_per_setting():
    params = paper_maze()
    r = evaluate(east, params=params, n_starts=200, horizon=50, seed=3)
    cached = baselines(params, 200, 50, 3)
    assert baselines(paper_maze(), 200, 50, 3) is cached  # equal parameters: no rerun
    assert math.isfinite(r.score)
    # any parameter that changes the numbers gives a new entry, never the stale one
    for other in (
        baselines(params, 200, 60, 3),
        baselines(params, 200, 50, 4),
        baselines(paper_maze(noise=0.02), 200, 50, 3),
    ):
        assert other is not cached
        assert other[0].J != cached[0].J


def test_evaluate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n_starts"):
        evaluate(east, n_starts=0)


def test_failure_ends_are_evaluates_failures_and_a_constant_heading_ends_blocked():
    r = evaluate(east, n_starts=200, horizon=50, seed=3)
    fails = failure_ends(east, n_starts=200, horizon=50, seed=3)
    assert len(fails["index"]) == round((1.0 - r.success_rate) * 200) > 0
    assert fails["end"].shape == (len(fails["index"]), 2)
    # heading east for 50 moves: the episodes that reach no exit are pushing into a wall
    assert fails["blocked"].mean() > 0.8  # (the move noise, sd 0.01, lets a few slide along it)
    # the same episodes as evaluate's: the starts of the failures are evaluate's starts
    assert fails["index"].max() < 200 and len(set(fails["index"].tolist())) == len(fails["index"])
    with pytest.raises(ValueError, match="blocked_moves"):
        failure_ends(east, n_starts=10, horizon=5, blocked_moves=6)
