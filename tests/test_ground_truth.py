"""Ground truth: grid value iteration against hand-computed values; the fine reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rljc_jax.envs.maze import make_maze, paper_maze, rollout, sample_free_positions
from rljc_jax.envs.maze.ground_truth import (
    fine_reference,
    grid_centres,
    grid_value_iteration,
)

pytestmark = pytest.mark.optimized  # compute-bound solves and sensing (tests/conftest.py)

G = 0.9


def test_grid_vi_open_room_is_discounted_manhattan_distance():
    # 5 x 5 grid; the exit box contains only the centre of cell (iy, ix) = (4, 4).
    params = make_maze(np.zeros((0, 4)), [[0.8, 0.8, 1.0, 1.0]])
    res = grid_value_iteration(params, n=5)
    iy, ix = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    d = (4 - iy) + (4 - ix)
    want = np.where(d == 0, 0.0, 100.0 * G ** np.maximum(d - 1, 0))
    np.testing.assert_allclose(np.asarray(res.values), want, rtol=1e-5)
    is_exit = np.asarray(res.is_exit)
    assert is_exit.sum() == 1 and is_exit[4, 4]
    policy = np.asarray(res.policy)
    assert np.all(np.isin(policy[~is_exit], [0, 1]))  # right or up


def test_grid_vi_wall_forces_detour():
    # 3 x 3 grid, exit = cell (2, 2). Wall x = 1/3, y in [0.34, 1]: blocks ix 0 <-> 1 on rows 1, 2.
    params = make_maze([[1 / 3, 0.34, 1 / 3, 1.0]], [[2 / 3, 2 / 3, 1.0, 1.0]])
    res = grid_value_iteration(params, n=3)
    want = np.array(
        [
            [72.9, 81.0, 90.0],  # iy = 0 (bottom row)
            [65.61, 90.0, 100.0],  # iy = 1
            [59.049, 100.0, 0.0],  # iy = 2: (2, 0) must go down twice, around the wall
        ]
    )
    np.testing.assert_allclose(np.asarray(res.values), want, rtol=1e-5)
    assert int(res.policy[2, 0]) == 3 and int(res.policy[1, 0]) == 3  # down, down
    assert int(res.policy[0, 0]) == 0  # then right


def test_grid_vi_paper_maze_50():
    params = paper_maze()
    res = grid_value_iteration(params)
    v, is_exit = np.asarray(res.values), np.asarray(res.is_exit)
    assert v.shape == (50, 50) and int(res.iterations) < 2000
    assert np.all(v[is_exit] == 0) and is_exit.sum() == 36 + 30  # 6 x 6 and 5 x 6 centres
    assert v.max() == pytest.approx(100.0) and v[~is_exit].min() > 0  # every cell reaches an exit
    # Bellman optimality holds at the fixed point: V = max_a (r + gamma V')
    again = grid_value_iteration(params, tol=1e-6)
    np.testing.assert_allclose(v, np.asarray(again.values), atol=1e-3)
    # the shelf under exit A: the cell just below it is worth less than the one just above it
    assert v[37, 2] < 0.01 * v[38, 2]  # y = 0.75 vs 0.77 (wall at 0.76), x = 0.05


@pytest.fixture(scope="module")
def paper_reference():
    return fine_reference(paper_maze())  # cached for the whole session (also used by evaluate)


@pytest.mark.slow  # the paper maze's fine reference solve (13 s)
def test_fine_reference_shapes_and_jittable_interpolants(paper_reference):
    ref = paper_reference
    assert ref.values.shape == (100, 100) and ref.q.shape == (100, 100, 64)
    assert ref.headings.shape == (64,) and 0 < ref.iterations < 1000
    centres = grid_centres(100).reshape(-1, 2)
    v = jax.jit(ref.value_at)(centres)
    np.testing.assert_allclose(np.asarray(v), np.asarray(ref.values).reshape(-1), atol=1e-3)
    pts = jax.random.uniform(jax.random.PRNGKey(0), (500, 2))
    np.testing.assert_allclose(
        np.asarray(jax.jit(ref.value_at)(pts)), np.asarray(ref.value_at(pts)), atol=1e-4
    )
    h = np.asarray(jax.jit(ref.policy)(pts))
    assert h.shape == (500,) and h.dtype == np.float32 and np.all((h >= 0) & (h < 360))
    assert fine_reference(paper_maze()) is ref  # cached
    # does not leak through the shelf under exit A (wall y = 0.76, x in [0, 0.6])
    below, above = ref.value_at(jnp.array([[0.05, 0.755], [0.05, 0.765]]))
    assert float(below) < 0.2 * float(above)


@pytest.mark.slow  # the paper maze's fine reference solve
def test_fine_reference_policy_succeeds_and_matches_its_values(paper_reference):
    ref, params = paper_reference, paper_maze()
    starts = sample_free_positions(jax.random.PRNGKey(123), params, 1000)
    res = rollout(jax.random.PRNGKey(7), params, ref.policy, starts, 100)
    success = float(np.mean(np.asarray(res.success)))
    ret = float(np.mean(np.asarray(res.discounted_return)))
    predicted = float(jnp.mean(ref.value_at(starts)))
    print(f"fine reference on paper maze: success {success:.3f}, J {ret:.2f}, V {predicted:.2f}")
    assert success >= 0.99
    assert abs(ret - predicted) < 0.05 * predicted  # the values are what the policy earns


@pytest.mark.slow  # two fine solves, about 12 s cold
def test_fine_reference_small_and_hard_mazes_fast_settings():
    from rljc_jax.envs.maze import hard_maze, small_maze

    for params in (small_maze(), hard_maze()):
        ref = fine_reference(params, grid=64, headings=32, samples=8)
        starts = sample_free_positions(jax.random.PRNGKey(1), params, 300)
        res = rollout(jax.random.PRNGKey(2), params, ref.policy, starts, 100)
        assert float(np.mean(np.asarray(res.success))) >= 0.97


def test_fine_reference_is_read_back_from_its_file_and_solved_again_when_it_is_unreadable(
    tmp_path, monkeypatch
):
    from rljc_jax.envs.maze import ground_truth as gt
    from rljc_jax.envs.maze import small_maze

    params, args = small_maze(), {"grid": 8, "headings": 8, "samples": 2}
    solved = fine_reference(params, **args, cache=tmp_path)
    (path,) = tmp_path.glob("fine_*.npz")
    monkeypatch.setattr(gt, "_FINE_CACHE", {})

    def no_solve(*a):
        raise AssertionError("solved again")

    with monkeypatch.context() as m:
        m.setattr(gt, "_solve_fine", no_solve)
        read = fine_reference(params, **args, cache=tmp_path)
    np.testing.assert_array_equal(np.asarray(read.values), np.asarray(solved.values))
    np.testing.assert_array_equal(np.asarray(read.q), np.asarray(solved.q))
    assert read.iterations == solved.iterations
    # another argument is another file; a corrupt file is solved again and rewritten
    monkeypatch.setattr(gt, "_FINE_CACHE", {})
    fine_reference(params, **args, gamma=0.8, cache=tmp_path)
    assert len(list(tmp_path.glob("fine_*.npz"))) == 2
    path.write_bytes(b"not a solution")
    monkeypatch.setattr(gt, "_FINE_CACHE", {})
    again = fine_reference(params, **args, cache=tmp_path)
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(solved.values))
    assert np.load(path)["v"].shape == (64,)
    # no cache: nothing written; an unwritable cache folder is skipped
    monkeypatch.setattr(gt, "_FINE_CACHE", {})
    fine_reference(params, **args, cache=False, seed=1)
    assert len(list(tmp_path.glob("fine_*.npz"))) == 2
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setattr(gt, "_FINE_CACHE", {})
    fine_reference(params, **args, cache=blocker / "sub")


def test_fine_reference_rejects_bad_settings():
    with pytest.raises(ValueError, match="headings"):
        fine_reference(paper_maze(), headings=2)


def test_q_at_matches_the_solver_q_and_policy_agreement_ranks_policies():
    """``q_at`` at the grid centres and headings equals the solver's Q table (same noise, same
    V); the reference policy agrees with itself everywhere, a constant heading far less."""
    from rljc_jax.envs.maze.evaluate import ReferenceSettings, policy_agreement
    from rljc_jax.envs.maze.ground_truth import grid_centres

    params = paper_maze()
    ref = fine_reference(params, grid=20, headings=8, samples=4)
    g = 20
    points = jnp.asarray(grid_centres(g).reshape(-1, 2))
    for k in (0, 3):
        q = ref.q_at(points, jnp.full((g * g,), ref.headings[k]))
        np.testing.assert_allclose(np.asarray(q), np.asarray(ref.q).reshape(g * g, 8)[:, k],
                                   rtol=1e-4, atol=1e-3)  # fmt: skip
    settings = ReferenceSettings(grid=20, headings=8, samples=4)
    assert policy_agreement(ref.policy, params, reference=settings) > 0.95
    east = policy_agreement(lambda p: jnp.zeros(p.shape[0]), params, reference=settings)
    assert east < 0.8
