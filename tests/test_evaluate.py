"""evaluate(): normalized score 0 for random headings, 1 for the reference; caching."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from rljc_jax.envs.maze import paper_maze, random_policy
from rljc_jax.envs.maze.evaluate import (
    EvalResult,
    ReferenceSettings,
    baselines,
    evaluate,
    failure_ends,
    wall_distance,
)
from rljc_jax.envs.maze.ground_truth import fine_reference

pytestmark = pytest.mark.slow  # an experiment, a notebook or a full fit per test


def east(positions):
    return jnp.zeros(positions.shape[:1], jnp.float32)


@pytest.mark.optimized  # compute-bound (tests/conftest.py)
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


@pytest.mark.optimized  # compute-bound (tests/conftest.py)
def test_baselines_are_cached_per_setting():
    params, coarse = paper_maze(), ReferenceSettings(grid=30)  # coarse: a quick solve
    r = evaluate(east, params=params, n_starts=200, horizon=50, seed=3, reference=coarse)
    cached = baselines(params, 200, 50, 3, reference=coarse)
    assert baselines(paper_maze(), 200, 50, 3, reference=coarse) is cached  # no rerun
    assert math.isfinite(r.score)
    # any parameter that changes the numbers gives a new entry, never the stale one
    for other in (
        baselines(params, 200, 60, 3, reference=coarse),
        baselines(params, 200, 50, 4, reference=coarse),
        baselines(paper_maze(noise=0.02), 200, 50, 3, reference=coarse),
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
    # a blocked move east ends less than a step (plus the noise) short of a wall or the border
    assert np.all(fails["wall_distance"][fails["blocked"]] < 0.08)


def test_wall_distance_against_a_loop_over_walls():
    params = paper_maze()
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.2, 1.2, (300, 2)).astype(np.float32)
    want = []
    for x in p.astype(np.float64):  # the oracle: each wall sampled at 20,001 points
        best = np.inf
        border = [[0, 0, 1, 0], [1, 0, 1, 1], [1, 1, 0, 1], [0, 1, 0, 0]]
        for x0, y0, x1, y1 in np.concatenate([np.asarray(params.walls, np.float64), border]):
            t = np.linspace(0.0, 1.0, 20001)[:, None]
            seg = np.array([x0, y0]) + t * np.array([x1 - x0, y1 - y0])
            best = min(best, np.min(np.linalg.norm(seg - x, axis=1)))
        want.append(best)
    np.testing.assert_allclose(wall_distance(params, p), want, atol=1e-4)
    # known answers: the divider x = 0.46 (y 0..0.46), beside it and past its top
    np.testing.assert_allclose(wall_distance(params, [[0.45, 0.1], [0.46, 0.5]]), [0.01, 0.04],
                               atol=1e-6)  # fmt: skip
