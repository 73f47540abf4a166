"""Maze simulator: JAX step vs the NumPy oracle, hand-made geometry, noise, exits, API."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rljc_jax.envs import maze
from rljc_jax.envs.maze import (
    EXIT_REWARD,
    GAMMA,
    NOT_REACHED,
    MazeParams,
    collect_policy,
    collect_random,
    get_maze,
    make_maze,
    paper_maze,
    random_policy,
    reset,
    reset_batch,
    resolve_move,
    rollout,
    sample_free_positions,
    small_maze,
    step,
    step_batch,
)
from rljc_jax.testing import maze_reference as ref

resolve_jit = jax.jit(resolve_move)
step_jit = jax.jit(step)
step_batch_jit = jax.jit(step_batch)


def raw_params(walls, exits, step_len=0.05, noise=0.01):
    """Unvalidated params (lets hand-made cases put walls anywhere)."""
    return MazeParams(
        jnp.asarray(walls, jnp.float32).reshape(-1, 4),
        jnp.asarray(exits, jnp.float32).reshape(-1, 4),
        jnp.float32(step_len),
        jnp.float32(noise),
    )


def jax_resolve(params, pos, target):
    nxt, r, d = resolve_jit(jnp.asarray(pos, jnp.float32), jnp.asarray(target, jnp.float32), params)
    return np.asarray(nxt), float(r), bool(d)


def check_against_oracle(params, pos, target):
    got = jax_resolve(params, pos, target)
    want = ref.resolve_move(pos, target, np.asarray(params.walls), np.asarray(params.exits))
    np.testing.assert_array_equal(got[0], want[0])
    assert got[1] == want[1] and got[2] == want[2]
    return got


# ---------------------------------------------------------------------------------------------
# Random cases against the NumPy oracle.

# Coordinates on a 1/16 lattice: float32 products are exact, so degenerate cases (touching,
# collinear) occur often and both implementations must agree on them exactly.
lattice = st.integers(-2, 18).map(lambda i: i / 16.0)
inside = st.integers(0, 16).map(lambda i: i / 16.0)
point = st.tuples(lattice, lattice)
wall = st.tuples(inside, inside, inside, inside)


@settings(max_examples=300, deadline=None)
@given(pos=st.tuples(inside, inside), target=point, walls=st.lists(wall, min_size=3, max_size=3))
def test_resolve_matches_oracle_on_lattice(pos, target, walls):
    exits = [[0.75, 0.75, 1.0, 1.0], [0.0, 0.0, 0.125, 0.25]]
    check_against_oracle(raw_params(walls, exits), pos, target)


unit = st.floats(0.0, 1.0, width=32)


@settings(max_examples=200, deadline=None)
@given(x=unit, y=unit, heading=st.floats(-720.0, 720.0, width=32), seed=st.integers(0, 2**31 - 1))
def test_step_matches_oracle_random_floats(x, y, heading, seed):
    params = paper_maze()
    key = jax.random.PRNGKey(seed)
    pos = np.array([x, y], np.float32)
    got = step_jit(key, jnp.asarray(pos), jnp.float32(heading), params)
    noise = np.asarray(jax.random.normal(key, (2,), jnp.float32))
    want = ref.step(pos, heading, noise, params.walls, params.exits, 0.05, 0.01)
    np.testing.assert_allclose(np.asarray(got[0]), want[0], atol=1e-6)
    assert float(got[1]) == want[1] and bool(got[2]) == want[2]


def test_step_batch_matches_oracle_on_many_random_moves():
    params = paper_maze()
    n = 3000
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(7), 3)
    pos = np.asarray(sample_free_positions(k1, params, n))
    heading = np.asarray(jax.random.uniform(k2, (n,), jnp.float32, 0.0, 360.0))
    keys = jax.random.split(k3, n)
    nxt, r, d = step_batch_jit(keys, jnp.asarray(pos), jnp.asarray(heading), params)
    noise = np.asarray(jax.vmap(lambda k: jax.random.normal(k, (2,), jnp.float32))(keys))
    walls, exits = np.asarray(params.walls), np.asarray(params.exits)
    blocked = 0
    for i in range(n):
        want = ref.step(pos[i], heading[i], noise[i], walls, exits, 0.05, 0.01)
        np.testing.assert_allclose(np.asarray(nxt[i]), want[0], atol=1e-6)
        assert float(r[i]) == want[1] and bool(d[i]) == want[2]
        blocked += bool(np.all(want[0] == pos[i]))
    assert 0.05 * n < blocked < 0.5 * n  # both branches exercised


# ---------------------------------------------------------------------------------------------
# Hand-made geometry. One vertical wall x = 0.5, y in [0.25, 0.75]; a second one at x = 0.625.

WALLS = [[0.5, 0.25, 0.5, 0.75], [0.625, 0.25, 0.625, 0.75]]
EXITS = [[0.75, 0.0, 1.0, 0.125]]
P = raw_params(WALLS, EXITS)


def moved(pos, target):
    nxt, r, d = check_against_oracle(P, pos, target)
    assert r == (EXIT_REWARD if d else 0.0)
    return not np.array_equal(nxt, np.asarray(pos, np.float32))


def test_graze_wall_end_is_blocked():
    assert not moved((0.375, 0.75), (0.5625, 0.75))  # passes through the end point (0.5, 0.75)
    assert not moved((0.4375, 0.8125), (0.5625, 0.6875))  # diagonal through the end point
    assert moved((0.4375, 0.8125), (0.5625, 0.8125))  # just above the end: free
    assert moved((0.375, 0.0), (0.5625, 0.125))  # below the wall: free


def test_end_on_wall_or_start_touching_is_blocked():
    assert not moved((0.4375, 0.5), (0.5, 0.5))  # ends on the wall
    assert not moved((0.4375, 0.75), (0.5, 0.75))  # ends on the end point


def test_run_along_wall():
    assert not moved((0.5, 0.125), (0.5, 0.3125))  # collinear, overlaps the wall
    assert not moved((0.5, 0.125), (0.5, 0.25))  # collinear, touches its end
    assert moved((0.5, 0.0625), (0.5, 0.1875))  # collinear, disjoint: allowed
    assert moved((0.5, 0.8125), (0.5, 0.875))  # collinear above the wall


def test_cross_two_walls():
    assert not moved((0.4375, 0.5), (0.6875, 0.5))
    assert not moved((0.5625, 0.5), (0.6875, 0.5))  # the second only
    assert moved((0.5625, 0.5), (0.5625, 0.625))  # between the two walls, parallel


def test_leave_square_at_corner():
    assert not moved((0.96875, 0.96875), (1.0078125, 1.0078125))
    assert not moved((0.96875, 0.96875), (1.0078125, 0.984375))  # only x leaves
    assert moved((0.96875, 0.96875), (1.0, 1.0))  # exactly on the corner: inside (closed)
    assert not moved((0.03125, 0.03125), (-0.0001, 0.0))
    assert moved((0.03125, 0.03125), (0.0, 0.0))


def test_exit_border_is_inside():
    for target in [(0.875, 0.125), (0.75, 0.0625), (0.75, 0.125), (1.0, 0.0)]:
        nxt, r, d = check_against_oracle(P, (0.6875, 0.1875), target)
        assert d and r == EXIT_REWARD and np.array_equal(nxt, np.float32(target))
    just_out = (0.875, float(np.nextafter(np.float32(0.125), np.float32(1))))
    nxt, r, d = check_against_oracle(P, (0.6875, 0.1875), just_out)
    assert not d and r == 0.0 and np.array_equal(nxt, np.float32(just_out))
    # passing through the exit box and ending outside it does not exit
    nxt, r, d = check_against_oracle(P, (0.875, 0.1875), (0.875, 0.0))
    assert d  # ends on the bottom border of the square, inside the box
    nxt, r, d = check_against_oracle(P, (0.6875, 0.0625), (1.0, 0.140625))
    assert not d and r == 0.0  # crosses the box, ends above it


def test_nan_and_inf_actions_are_forbidden_moves():
    params = paper_maze()
    pos = jnp.array([0.5, 0.5], jnp.float32)
    for bad in (jnp.nan, jnp.inf, -jnp.inf):
        nxt, r, d = step_jit(jax.random.PRNGKey(0), pos, jnp.float32(bad), params)
        np.testing.assert_array_equal(np.asarray(nxt), np.asarray(pos))
        assert float(r) == 0.0 and not bool(d)
        want = ref.step(
            np.asarray(pos), float(bad), np.zeros(2), params.walls, params.exits, 0.05, 0
        )
        np.testing.assert_array_equal(want[0], np.asarray(pos))
    nan_target = jax_resolve(params, (0.5, 0.5), (np.nan, 0.5))
    assert np.array_equal(nan_target[0], np.float32([0.5, 0.5])) and not nan_target[2]

    def nan_policy(p):
        return jnp.full(p.shape[:1], jnp.nan)

    starts = sample_free_positions(jax.random.PRNGKey(1), params, 16)
    res = rollout(jax.random.PRNGKey(2), params, nan_policy, starts, 5, trajectory=True)
    assert np.all(np.isfinite(np.asarray(res.trajectory)))
    np.testing.assert_array_equal(np.asarray(res.trajectory[-1]), np.asarray(starts))
    assert not np.any(np.asarray(res.success))


def test_action_shape_one_accepted():
    params = paper_maze()
    key, pos = jax.random.PRNGKey(3), jnp.array([0.3, 0.3], jnp.float32)
    a = step_jit(key, pos, jnp.float32(45.0), params)
    b = step_jit(key, pos, jnp.array([45.0], jnp.float32), params)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))


# ---------------------------------------------------------------------------------------------
# Noise, exits, determinism.


def test_noise_statistics_in_open_space():
    params = small_maze()  # wall at y = 0.5, x in [0.3, 0.7]; exits in corners
    n = 20000
    pos = jnp.tile(jnp.array([[0.5, 0.3]], jnp.float32), (n, 1))
    keys = jax.random.split(jax.random.PRNGKey(11), n)
    for heading, mean in ((0.0, (0.05, 0.0)), (90.0, (0.0, 0.05)), (225.0, (-0.03536, -0.03536))):
        nxt, r, d = step_batch_jit(keys, pos, jnp.full((n,), heading, jnp.float32), params)
        disp = np.asarray(nxt - pos, np.float64)
        assert not np.any(np.asarray(d)) and np.all(np.asarray(r) == 0)
        np.testing.assert_allclose(disp.mean(0), mean, atol=4e-4)  # se = 7e-5
        np.testing.assert_allclose(disp.std(0), [0.01, 0.01], rtol=0.03)
        assert abs(np.corrcoef(disp.T)[0, 1]) < 0.03


def test_noise_free_step_is_exact_heading():
    params = make_maze(np.zeros((0, 4)), [[0.9, 0.9, 1.0, 1.0]], step=0.1, noise=0.0)
    nxt, _, _ = step_jit(jax.random.PRNGKey(0), jnp.array([0.5, 0.5]), jnp.float32(90.0), params)
    np.testing.assert_allclose(np.asarray(nxt), [0.5, 0.6], atol=1e-6)
    nxt, _, _ = step_jit(jax.random.PRNGKey(0), jnp.array([0.5, 0.5]), jnp.float32(180.0), params)
    np.testing.assert_allclose(np.asarray(nxt), [0.4, 0.5], atol=1e-6)


def test_exits_terminate_with_reward_100_and_only_then():
    params = small_maze()
    t = collect_random(jax.random.PRNGKey(5), params, 20000)
    reward, done = np.asarray(t.reward), np.asarray(t.done)
    nxt, exits = np.asarray(t.next_pos), np.asarray(params.exits)
    in_exit = np.any(
        (nxt[:, None, 0] >= exits[None, :, 0])
        & (nxt[:, None, 0] <= exits[None, :, 2])
        & (nxt[:, None, 1] >= exits[None, :, 1])
        & (nxt[:, None, 1] <= exits[None, :, 3]),
        axis=1,
    )
    assert done.sum() > 100
    np.testing.assert_array_equal(done, in_exit)
    np.testing.assert_array_equal(reward, np.where(done, 100.0, 0.0))


def test_collect_random_shapes_and_distribution():
    params = paper_maze()
    t = collect_random(jax.random.PRNGKey(0), params, 10000)
    assert t.pos.shape == (10000, 2) and t.pos.dtype == jnp.float32
    assert t.action.shape == (10000, 1) and t.action.dtype == jnp.float32
    assert t.reward.shape == (10000,) and t.done.shape == (10000,) and t.done.dtype == jnp.bool_
    assert t.next_pos.shape == (10000, 2)
    a = np.asarray(t.action[:, 0])
    assert a.min() >= 0 and a.max() < 360 and abs(a.mean() - 180) < 5
    free = jax.vmap(maze.is_free, (0, None))(t.pos, params)
    assert bool(jnp.all(free))
    # moves have the right length when allowed and not stopped at an exit
    moved = np.any(np.asarray(t.pos != t.next_pos), axis=1)
    length = np.linalg.norm(np.asarray(t.next_pos - t.pos)[moved], axis=1)
    assert abs(length.mean() - 0.05) < 0.003
    # positions are uniform over the free area: quadrant counts roughly equal (exits aside)
    pos = np.asarray(t.pos)
    assert 0.2 < np.mean(pos[:, 0] < 0.5) < 0.8 and 0.2 < np.mean(pos[:, 1] < 0.5) < 0.8


def test_determinism_under_key():
    params = paper_maze()
    a = collect_random(jax.random.PRNGKey(42), params, 500)
    b = collect_random(jax.random.PRNGKey(42), params, 500)
    c = collect_random(jax.random.PRNGKey(43), params, 500)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.pos), np.asarray(c.pos))
    s1 = step_jit(jax.random.PRNGKey(1), jnp.array([0.3, 0.3]), jnp.float32(10.0), params)
    s2 = step_jit(jax.random.PRNGKey(1), jnp.array([0.3, 0.3]), jnp.float32(10.0), params)
    np.testing.assert_array_equal(np.asarray(s1[0]), np.asarray(s2[0]))


def test_collect_random_does_not_retrace():
    params = paper_maze()
    collect_random(jax.random.PRNGKey(0), params, 321)
    size = collect_random._cache_size()
    collect_random(jax.random.PRNGKey(1), params, 321)
    collect_random(jax.random.PRNGKey(2), paper_maze(noise=0.02), 321)  # same shapes
    assert collect_random._cache_size() == size


def test_single_and_vmapped_forms_agree():
    params = paper_maze()
    keys = jax.random.split(jax.random.PRNGKey(9), 8)
    starts = jax.jit(reset_batch)(keys, params)
    assert starts.shape == (8, 2)
    reset_jit = jax.jit(reset)
    for i in range(8):
        np.testing.assert_array_equal(np.asarray(reset_jit(keys[i], params)), np.asarray(starts[i]))
    heading = jnp.linspace(0, 315, 8)
    batch = step_batch_jit(keys, starts, heading, params)
    for i in range(8):
        single = step_jit(keys[i], starts[i], heading[i], params)
        np.testing.assert_array_equal(np.asarray(single[0]), np.asarray(batch[0][i]))
        assert bool(single[2]) == bool(batch[2][i])


def test_reset_is_free_and_in_square():
    params = paper_maze()
    keys = jax.random.split(jax.random.PRNGKey(4), 2000)
    pos = np.asarray(jax.jit(reset_batch)(keys, params))
    assert np.all((pos >= 0) & (pos <= 1))
    assert bool(jnp.all(jax.vmap(maze.is_free, (0, None))(jnp.asarray(pos), params)))


def test_params_are_a_pytree_and_vmap_over_mazes():
    a, b = paper_maze(noise=0.0), paper_maze(noise=0.02)
    leaves, treedef = jax.tree_util.tree_flatten(a)
    assert len(leaves) == 4
    stacked = jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), a, b)
    key, pos = jax.random.PRNGKey(0), jnp.array([0.3, 0.3], jnp.float32)
    out = jax.jit(jax.vmap(step, in_axes=(None, None, None, 0)))(key, pos, 0.0, stacked)
    np.testing.assert_allclose(np.asarray(out[0][0]), [0.35, 0.3], atol=1e-6)  # noise 0
    assert not np.allclose(np.asarray(out[0][1]), [0.35, 0.3], atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Rollouts.


def test_rollout_freezes_finished_episodes_and_discounts():
    params = small_maze()
    starts = sample_free_positions(jax.random.PRNGKey(0), params, 256)
    res = rollout(
        jax.random.PRNGKey(1), params, random_policy, starts, 60, policy_takes_key=True,
        trajectory=True,
    )  # fmt: skip
    traj, steps = np.asarray(res.trajectory), np.asarray(res.steps)
    success, ret = np.asarray(res.success), np.asarray(res.discounted_return)
    assert traj.shape == (61, 256, 2)
    np.testing.assert_array_equal(traj[0], np.asarray(starts))
    assert success.sum() > 20 and (~success).sum() > 20
    np.testing.assert_array_equal(steps[~success], NOT_REACHED)
    assert np.all((steps[success] >= 1) & (steps[success] <= 60))
    np.testing.assert_allclose(ret[success], 100 * GAMMA ** (steps[success] - 1.0), rtol=1e-5)
    np.testing.assert_array_equal(ret[~success], 0.0)
    for i in np.nonzero(success)[0]:
        frozen = traj[steps[i] :, i]
        assert np.all(frozen == frozen[0])  # no move after the exit
        assert not np.all(traj[steps[i] - 1, i] == frozen[0])  # the last move entered the exit


def test_rollout_matches_manual_stepping():
    params = paper_maze()
    starts = sample_free_positions(jax.random.PRNGKey(3), params, 4)

    def east(p):
        return jnp.zeros(p.shape[:1], jnp.float32)

    key = jax.random.PRNGKey(5)
    res = rollout(key, params, east, starts, 3, trajectory=True)
    pos = starts
    for t in range(3):
        key, _, k_step = jax.random.split(key, 3)
        pos, _, _ = step_batch_jit(jax.random.split(k_step, 4), pos, east(pos), params)
        np.testing.assert_array_equal(np.asarray(res.trajectory[t + 1]), np.asarray(pos))


# ---------------------------------------------------------------------------------------------
# Construction and registry.


@pytest.mark.parametrize(
    "walls, exits, step_len, noise, match",
    [
        ([[0.1, 0.1, 1.2, 0.1]], [[0.9, 0.9, 1.0, 1.0]], 0.05, 0.01, "outside"),
        ([[0.1, 0.1, 0.5, 0.1]], [[0.9, 0.9, 1.1, 1.0]], 0.05, 0.01, "outside"),
        ([[0.5, 0.0, 0.5, 1.0]], [[0.4, 0.4, 0.6, 0.6]], 0.05, 0.01, "exit"),  # crosses
        ([[0.45, 0.45, 0.55, 0.55]], [[0.4, 0.4, 0.6, 0.6]], 0.05, 0.01, "exit"),  # inside
        ([[0.4, 0.0, 0.4, 0.4]], [[0.4, 0.4, 0.6, 0.6]], 0.05, 0.01, "exit"),  # touches
        ([[0.1, 0.1, 0.5, 0.1]], [[0.9, 0.9, 1.0, 1.0]], 0.0, 0.01, "step"),
        ([[0.1, 0.1, 0.5, 0.1]], [[0.9, 0.9, 1.0, 1.0]], -0.1, 0.01, "step"),
        ([[0.1, 0.1, 0.5, 0.1]], [[0.9, 0.9, 1.0, 1.0]], 0.05, -0.01, "noise"),
        ([[0.1, 0.1, 0.5]], [[0.9, 0.9, 1.0, 1.0]], 0.05, 0.01, "shape"),
        ([[0.1, 0.1, 0.5, 0.1]], [0.9, 0.9, 1.0, 1.0], 0.05, 0.01, "shape"),
        ([[0.1, 0.1, 0.5, 0.1]], np.zeros((0, 4)), 0.05, 0.01, "shape"),
        ([[0.1, 0.1, 0.1, 0.1]], [[0.9, 0.9, 1.0, 1.0]], 0.05, 0.01, "zero length"),
        ([[0.1, 0.1, 0.5, 0.1]], [[0.95, 0.9, 0.9, 1.0]], 0.05, 0.01, "xmin < xmax"),
        ([[0.1, np.nan, 0.5, 0.1]], [[0.9, 0.9, 1.0, 1.0]], 0.05, 0.01, "non-finite"),
        (np.zeros((0, 4)), [[0.0, 0.0, 1.0, 1.0]], 0.05, 0.01, "cover"),
    ],
)
def test_invalid_mazes_raise(walls, exits, step_len, noise, match):
    with pytest.raises(ValueError, match=match):
        make_maze(walls, exits, step_len, noise)


def test_registry():
    for name, builder in maze.MAZES.items():
        p = get_maze(name)
        assert isinstance(p, MazeParams) and p.exits.shape[0] == 2
        np.testing.assert_array_equal(np.asarray(p.walls), np.asarray(builder().walls))
    assert float(get_maze("paper", step=0.1).step) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="unknown maze 'nope'.*hard.*paper.*small"):
        get_maze("nope")


def _east(positions):
    return jnp.zeros(positions.shape[:1], jnp.float32)


def test_collect_policy_follows_the_policy_and_the_dynamics():
    params = paper_maze()
    key = jax.random.PRNGKey(3)
    n, length = 250, 20  # 13 walkers; the last one's transitions are cut at n
    t = collect_policy(key, params, _east, n, 0.0, length)
    assert t.pos.shape == (n, 2) and t.action.shape == (n, 1) and t.done.shape == (n,)
    np.testing.assert_array_equal(np.asarray(t.action), 0.0)  # epsilon 0: the policy's heading
    pos, nxt, done = (np.asarray(x) for x in (t.pos, t.next_pos, t.done))
    # within a walker, each move starts where the last one ended, unless it entered an exit
    same = np.arange(1, n) % length != 0
    cont = same & ~done[:-1]
    np.testing.assert_array_equal(pos[1:][cont], nxt[:-1][cont])
    assert np.all(np.asarray(jax.vmap(maze.is_free, in_axes=(0, None))(t.pos, params)))
    # every transition is one step of the simulator (the reward and the exit flag agree)
    np.testing.assert_array_equal(np.asarray(t.reward) > 0, done)
    # deterministic under the key; epsilon 1 is the uniform exploration
    t2 = collect_policy(key, params, _east, n, 0.0, length)
    np.testing.assert_array_equal(np.asarray(t2.next_pos), nxt)
    r = collect_policy(key, params, _east, n, 1.0, length)
    heading = np.asarray(r.action[:, 0])
    assert np.all((heading >= 0) & (heading < 360)) and heading.std() > 80


# ---------------------------------------------------------------------------------------------
# The maze with more to control: (heading, length, ignored ...) actions.


@settings(max_examples=150, deadline=None)
@given(
    x=unit,
    y=unit,
    heading=st.floats(-720.0, 720.0, width=32),
    length=st.floats(-0.5, 1.5, width=32),
    ignored=st.floats(-5.0, 5.0, width=32),
    seed=st.integers(0, 2**31 - 1),
)
def test_vector_action_step_matches_oracle(x, y, heading, length, ignored, seed):
    params = paper_maze()
    key = jax.random.PRNGKey(seed)
    pos = np.array([x, y], np.float32)
    action = jnp.array([heading, length, ignored], jnp.float32)
    got = step_jit(key, jnp.asarray(pos), action, params)
    noise = np.asarray(jax.random.normal(key, (2,), jnp.float32))
    want = ref.step(pos, heading, noise, params.walls, params.exits, 0.05, 0.01, length)
    np.testing.assert_allclose(np.asarray(got[0]), want[0], atol=1e-6)
    assert float(got[1]) == want[1] and bool(got[2]) == want[2]


def test_vector_action_length_scales_the_move_and_the_rest_is_ignored():
    params = make_maze(np.zeros((0, 4)), [[0.9, 0.9, 1.0, 1.0]], step=0.1, noise=0.0)
    pos, key = jnp.array([0.3, 0.3], jnp.float32), jax.random.PRNGKey(0)
    for length, want in ((1.0, 0.4), (0.5, 0.35), (0.0, 0.3), (2.0, 0.4), (-1.0, 0.3)):
        for rest in ([], [0.0], [0.9, -3.0]):
            nxt, _, _ = step_jit(key, pos, jnp.array([0.0, length, *rest], jnp.float32), params)
            np.testing.assert_allclose(np.asarray(nxt), [want, 0.3], atol=1e-6)
    for bad in (np.nan, np.inf, -np.inf):
        nxt, r, d = step_jit(key, pos, jnp.array([0.0, bad], jnp.float32), params)
        np.testing.assert_array_equal(np.asarray(nxt), np.asarray(pos))
        assert float(r) == 0.0 and not bool(d)


def test_collect_random_actions_extends_collect_random():
    params = paper_maze()
    key = jax.random.PRNGKey(4)
    base = maze.collect_random(key, params, 500)
    one = maze.collect_random_actions(key, params, 500, 1)
    for a, b in zip(base, one, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    four = maze.collect_random_actions(key, params, 4000, 4)
    act = np.asarray(four.action)
    assert act.shape == (4000, 4)
    assert 0.0 <= act[:, 0].min() and act[:, 0].max() < 360.0
    assert 0.0 <= act[:, 1:].min() and act[:, 1:].max() < 1.0
    np.testing.assert_allclose(act[:, 1:].mean(axis=0), 0.5, atol=0.03)
    # the stored next positions are the dynamics applied to the stored actions
    keys = jax.random.split(jax.random.split(key, 3)[2], 4000)
    nxt, r, d = step_batch_jit(keys, four.pos, four.action, params)
    np.testing.assert_allclose(np.asarray(nxt), np.asarray(four.next_pos), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(d), np.asarray(four.done))
    low, high = maze.action_bounds(4)
    assert low == [0.0] * 4 and high == [360.0, 1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="n_actions"):
        maze.action_bounds(0)


def test_rollout_takes_vector_actions():
    params = paper_maze()
    starts = sample_free_positions(jax.random.PRNGKey(1), params, 64)

    def heading_only(p):
        return jnp.full(p.shape[:1], 30.0)

    def full_length(p):
        return jnp.stack([jnp.full(p.shape[:1], 30.0), jnp.ones(p.shape[:1]),
                          jnp.zeros(p.shape[:1])], axis=1)  # fmt: skip

    def half_length(p):
        return full_length(p).at[:, 1].set(0.5)

    key = jax.random.PRNGKey(2)
    a = rollout(key, params, heading_only, starts, 8, trajectory=True)
    b = rollout(key, params, full_length, starts, 8, trajectory=True)
    c = rollout(key, params, half_length, starts, 8, trajectory=True)
    np.testing.assert_array_equal(np.asarray(a.trajectory), np.asarray(b.trajectory))
    first_b = np.linalg.norm(np.diff(np.asarray(b.trajectory[:2]), axis=0)[0], axis=1)
    first_c = np.linalg.norm(np.diff(np.asarray(c.trajectory[:2]), axis=0)[0], axis=1)
    both = (first_b > 0) & (first_c > 0)
    assert both.sum() > 40
    np.testing.assert_allclose(np.median(first_c[both] / first_b[both]), 0.5, atol=0.1)
