"""The continuous, noisy maze of the paper's section 4, as a vectorized JAX simulator.

Geometry and conventions (shared by the JAX code here and the NumPy oracle in
``rljc_jax.testing.maze_reference``):

- The maze is the closed unit square ``[0, 1]^2``; a position is ``float32[2] = (x, y)`` with
  ``y`` pointing up. (The tapestry pixel of ``(x, y)`` is ``col = x * 1280, row = (1 - y) * 1280``.)
- An action is a heading in degrees: ``0`` = +x, ``90`` = +y, counter-clockwise. Any finite real
  is accepted (it is used through ``cos``/``sin``, so it acts modulo 360); NaN or +-inf headings
  are treated as a *forbidden move*: position unchanged, reward 0, not done.
- One move: ``target = pos + step * (cos a, sin a) + noise * N(0, I_2)``.
- The maze with more to control gives the action more components:
  ``float32[k]`` with ``k >= 2`` is ``(heading, length, ignored ...)``: the move is
  ``target = pos + step * clip(length, 0, 1) * (cos a, sin a) + noise * N(0, I_2)`` and the
  components after the second change nothing. A one-component action is the paper's heading, so
  every function here takes either form (``collect_random_actions`` draws the longer ones); a
  NaN or infinite length is a forbidden move like a NaN heading.
- The move is **forbidden** (position unchanged, reward 0, not done) when
    * the target lies outside the closed square (a target exactly on the border is allowed), or
    * the closed segment ``[pos, target]`` intersects any wall, where a wall is the *closed* segment
      between its two end points. Touching counts: a move that grazes a wall end point, ends exactly
      on a wall, or runs along (collinear with and overlapping) a wall is forbidden. A collinear
      move that does not overlap the wall is allowed.
- Otherwise the agent moves to the target. If the target lies inside an exit box (closed:
  ``xmin <= x <= xmax and ymin <= y <= ymax``, so the border counts as inside) the move earns
  reward ``100`` and ends the episode (``done = True``); every other move earns ``0``. Only the
  target matters: a segment that passes through an exit box and ends outside it does not exit.
- Discount ``GAMMA = 0.9``.

Start states (``reset``, ``collect_random``) are uniform on ``[0, 1)^2`` restricted to *free*
positions: outside every exit box and not on any wall (rejection sampling, vectorized).

``MazeParams`` is a pytree (all fields are array leaves, so one can ``vmap`` over mazes of equal
wall/exit counts). Build it with ``make_maze`` (validated) or one of the registered layouts.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "GAMMA",
    "EXIT_REWARD",
    "NOT_REACHED",
    "MazeParams",
    "make_maze",
    "validate_maze",
    "paper_maze",
    "small_maze",
    "hard_maze",
    "MAZES",
    "get_maze",
    "segments_intersect",
    "resolve_move",
    "is_free",
    "reset",
    "reset_batch",
    "step",
    "step_batch",
    "sample_free_positions",
    "RandomTransitions",
    "collect_policy",
    "collect_random",
    "collect_random_actions",
    "action_bounds",
    "RolloutResult",
    "rollout",
    "random_policy",
]

GAMMA = 0.9
"""Discount factor of the task (paper section 4)."""
EXIT_REWARD = 100.0
"""Reward for entering an exit."""
NOT_REACHED = -1
"""``RolloutResult.steps`` sentinel: the episode did not reach an exit within the horizon."""


@jax.tree_util.register_dataclass
@dataclass(frozen=True, eq=False)
class MazeParams:
    """Maze layout and motion model. Construct with ``make_maze`` to validate."""

    walls: jax.Array  # float32[W, 4]  (x0, y0, x1, y1), closed segments
    exits: jax.Array  # float32[E, 4]  (xmin, ymin, xmax, ymax), closed boxes
    step: jax.Array  # float32[]  step length of one move
    noise: jax.Array  # float32[]  sd of the Gaussian noise on each coordinate


# --------------------------------------------------------------------------------------------
# Construction and validation (host side, NumPy).


def _np_segments_intersect(p, q, a, b) -> bool:
    """Closed-segment intersection on the host (float32 arithmetic), used by validation."""
    p, q, a, b = (np.asarray(v, np.float32) for v in (p, q, a, b))

    def orient(u, v, w):
        return np.sign((v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]))

    def within(u, v, w):
        return min(u[0], v[0]) <= w[0] <= max(u[0], v[0]) and min(u[1], v[1]) <= w[1] <= max(
            u[1], v[1]
        )

    d1, d2, d3, d4 = orient(a, b, p), orient(a, b, q), orient(p, q, a), orient(p, q, b)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return bool(
        (d1 == 0 and within(a, b, p))
        or (d2 == 0 and within(a, b, q))
        or (d3 == 0 and within(p, q, a))
        or (d4 == 0 and within(p, q, b))
    )


def _np_wall_touches_box(wall, box) -> bool:
    x0, y0, x1, y1 = wall
    xmin, ymin, xmax, ymax = box
    for x, y in ((x0, y0), (x1, y1)):
        if xmin <= x <= xmax and ymin <= y <= ymax:
            return True
    corners = [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)]
    return any(
        _np_segments_intersect((x0, y0), (x1, y1), corners[i], corners[(i + 1) % 4])
        for i in range(4)
    )


def validate_maze(walls, exits, step, noise) -> None:
    """Raise ``ValueError`` with a clear message if the layout is not a valid maze.

    Checks: shapes ``[W, 4]`` / ``[E, 4]`` with ``E >= 1``; finite values; walls of positive length
    inside the closed unit square; exits with ``xmin < xmax``, ``ymin < ymax`` inside the square;
    no wall touching or crossing an exit box; exits leaving some free space; ``step > 0``;
    ``noise >= 0``.
    """
    walls = np.asarray(walls, np.float32)
    exits = np.asarray(exits, np.float32)
    if walls.ndim != 2 or walls.shape[1] != 4:
        raise ValueError(f"walls must have shape [W, 4] (x0, y0, x1, y1), got {walls.shape}")
    if exits.ndim != 2 or exits.shape[1] != 4 or exits.shape[0] < 1:
        raise ValueError(
            f"exits must have shape [E, 4] (xmin, ymin, xmax, ymax) with E >= 1, got {exits.shape}"
        )
    for name, arr in (("walls", walls), ("exits", exits)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contain non-finite values")
        bad = np.nonzero(np.any((arr < 0.0) | (arr > 1.0), axis=1))[0]
        if bad.size:
            raise ValueError(f"{name} {bad.tolist()} lie (partly) outside the unit square [0, 1]^2")
    length = np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1])
    if np.any(length <= 0):
        raise ValueError(f"walls {np.nonzero(length <= 0)[0].tolist()} have zero length")
    degenerate = (exits[:, 0] >= exits[:, 2]) | (exits[:, 1] >= exits[:, 3])
    if np.any(degenerate):
        raise ValueError(
            f"exits {np.nonzero(degenerate)[0].tolist()} need xmin < xmax and ymin < ymax"
        )
    for i, wall in enumerate(walls):
        for j, box in enumerate(exits):
            if _np_wall_touches_box(wall, box):
                raise ValueError(f"wall {i} {wall.tolist()} touches or crosses exit {j}")
    area = float(np.sum((exits[:, 2] - exits[:, 0]) * (exits[:, 3] - exits[:, 1])))
    if area >= 0.95:
        raise ValueError(f"exits cover {area:.2f} of the square; no room left to move")
    step_f, noise_f = float(np.asarray(step)), float(np.asarray(noise))
    if not (np.isfinite(step_f) and step_f > 0):
        raise ValueError(f"step must be a positive finite number, got {step_f}")
    if not (np.isfinite(noise_f) and noise_f >= 0):
        raise ValueError(f"noise must be a non-negative finite number, got {noise_f}")


def make_maze(walls, exits, step: float = 0.05, noise: float = 0.01) -> MazeParams:
    """Validated ``MazeParams`` from walls ``[W, 4]``, exits ``[E, 4]``, step length, noise sd."""
    walls = np.asarray(walls, np.float32)
    if walls.size == 0:
        walls = walls.reshape(0, 4)
    validate_maze(walls, exits, step, noise)
    return MazeParams(
        walls=jnp.asarray(walls, jnp.float32),
        exits=jnp.asarray(exits, jnp.float32),
        step=jnp.asarray(step, jnp.float32),
        noise=jnp.asarray(noise, jnp.float32),
    )


def paper_maze(step: float = 0.05, noise: float = 0.01) -> MazeParams:
    """Default layout, in the spirit of the paper's Fig. 2a.

    Exit A in the top-left corner, exit B at the bottom-right corner. Glass walls: a long
    horizontal wall under exit A (reach it through the gap on the right), a vertical wall that
    splits the bottom half, a shelf over exit B (reach it from the left) and two baffles. Which
    exit is better depends on where the agent stands.

    Wall coordinates avoid the cell centres of the 50 x 50 and 100 x 100 ground-truth grids (odd
    multiples of 0.01 and 0.005), so no grid point lies on a wall.
    """
    walls = [
        [0.00, 0.76, 0.60, 0.76],  # shelf under exit A; gap x in (0.60, 1]
        [0.46, 0.00, 0.46, 0.46],  # vertical divider of the bottom half
        [0.70, 0.24, 1.00, 0.24],  # shelf over exit B; reach it from the left, below y = 0.24
        [0.76, 0.50, 0.76, 0.94],  # vertical baffle right of the gap
        [0.16, 0.465, 0.30, 0.605],  # diagonal baffle on the left
        [0.56, 0.60, 0.90, 0.60],  # ledge under the right gap
    ]
    exits = [
        [0.00, 0.88, 0.12, 1.00],  # exit A, top-left
        [0.90, 0.00, 1.00, 0.12],  # exit B, bottom-right
    ]
    return make_maze(walls, exits, step, noise)


def small_maze(step: float = 0.05, noise: float = 0.01) -> MazeParams:
    """Easy layout: two large exits in opposite corners and one short wall in the middle."""
    walls = [[0.30, 0.50, 0.70, 0.50]]
    exits = [[0.80, 0.80, 1.00, 1.00], [0.00, 0.00, 0.20, 0.20]]
    return make_maze(walls, exits, step, noise)


def hard_maze(step: float = 0.05, noise: float = 0.01) -> MazeParams:
    """Harder layout: small exits behind a zig-zag of long walls with narrow gaps."""
    walls = [
        [0.00, 0.20, 0.85, 0.20],
        [0.15, 0.40, 1.00, 0.40],
        [0.00, 0.60, 0.85, 0.60],
        [0.15, 0.80, 1.00, 0.80],
        [0.50, 0.80, 0.50, 0.92],
        [0.50, 0.00, 0.50, 0.10],
    ]
    exits = [[0.00, 0.92, 0.08, 1.00], [0.92, 0.00, 1.00, 0.08]]
    return make_maze(walls, exits, step, noise)


MAZES: dict[str, Callable[..., MazeParams]] = {
    "paper": paper_maze,
    "small": small_maze,
    "hard": hard_maze,
}
"""Registered layouts, by name."""


def get_maze(name: str, **kwargs) -> MazeParams:
    """The registered layout ``name`` (``paper``, ``small``, ``hard``); kwargs go to its builder."""
    try:
        builder = MAZES[name]
    except KeyError:
        raise ValueError(f"unknown maze {name!r}; known mazes: {sorted(MAZES)}") from None
    return builder(**kwargs)


# --------------------------------------------------------------------------------------------
# Geometry (JAX). Shapes: points float32[..., 2]; leading dims broadcast (same rank).


def _orient(a, b, c):
    """Sign of the cross product (b - a) x (c - a): +1 left turn, -1 right turn, 0 collinear."""
    cross = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        c[..., 0] - a[..., 0]
    )
    return jnp.sign(cross)


def _within_box(a, b, c):
    """``c`` lies in the axis-aligned bounding box of ``a`` and ``b`` (closed)."""
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    return jnp.all((lo <= c) & (c <= hi), axis=-1)


def segments_intersect(p, q, a, b):
    """Whether the closed segments ``[p, q]`` and ``[a, b]`` share at least one point.

    Touching (an end point on the other segment) and collinear overlap count as intersecting.
    Args: points ``float32[..., 2]`` of equal rank (broadcast). Returns ``bool[...]``.
    """
    d1, d2 = _orient(a, b, p), _orient(a, b, q)
    d3, d4 = _orient(p, q, a), _orient(p, q, b)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    touch = (
        ((d1 == 0) & _within_box(a, b, p))
        | ((d2 == 0) & _within_box(a, b, q))
        | ((d3 == 0) & _within_box(p, q, a))
        | ((d4 == 0) & _within_box(p, q, b))
    )
    return proper | touch


def _hits_any_wall(pos, target, walls):
    """``bool[]``: the closed segment ``pos -> target`` (float32[2]) touches a wall ``[W, 4]``."""
    p, q = pos[None, :], target[None, :]  # [1, 2]
    return jnp.any(segments_intersect(p, q, walls[:, :2], walls[:, 2:]))


def _in_boxes(point, boxes):
    """``bool[]``: ``point`` (float32[2]) lies in at least one closed box of ``[E, 4]``."""
    x, y = point[0], point[1]
    inside = (boxes[:, 0] <= x) & (x <= boxes[:, 2]) & (boxes[:, 1] <= y) & (y <= boxes[:, 3])
    return jnp.any(inside)


def _on_any_wall(point, walls):
    """``bool[]``: ``point`` (float32[2]) lies on a wall (closed segment)."""
    p = point[None, :]
    a, b = walls[:, :2], walls[:, 2:]
    return jnp.any((_orient(a, b, p) == 0) & _within_box(a, b, p))


def is_free(point, params: MazeParams):
    """``bool[]``: ``point`` is a legal non-terminal position (in the square, off walls, exits)."""
    in_square = jnp.all((point >= 0.0) & (point <= 1.0))
    return (
        in_square
        & ~_in_boxes(point, params.exits)
        & ~_on_any_wall(point, params.walls)
        & jnp.all(jnp.isfinite(point))
    )


def resolve_move(pos, target, params: MazeParams):
    """Apply the motion rules to an intended (already noisy) ``target``.

    Args:
      pos: float32[2] current position. target: float32[2] noisy target of the move.
    Returns:
      ``(next_pos float32[2], reward float32[], done bool[])``; see the module docstring.
    """
    finite = jnp.all(jnp.isfinite(target))
    safe_target = jnp.where(finite, target, pos)  # keep NaN out of the geometry
    in_square = jnp.all((safe_target >= 0.0) & (safe_target <= 1.0))
    allowed = finite & in_square & ~_hits_any_wall(pos, safe_target, params.walls)
    next_pos = jnp.where(allowed, safe_target, pos)
    done = allowed & _in_boxes(safe_target, params.exits)
    reward = jnp.where(done, jnp.float32(EXIT_REWARD), jnp.float32(0.0))
    return next_pos, reward, done


def _heading_vector(heading):
    """Unit vector float32[2] of a heading in degrees (float32[])."""
    rad = jnp.deg2rad(heading)
    return jnp.stack([jnp.cos(rad), jnp.sin(rad)])


# --------------------------------------------------------------------------------------------
# Functional environment API (single agent; vmapped forms below).


def step(key, state, action, params: MazeParams):
    """One move of one agent.

    Args:
      key: PRNG key for the noise (``noise_xy = params.noise * jax.random.normal(key, (2,))``).
      state: float32[2] position.
      action: heading in degrees, float32[] or float32[1]; or ``float32[k]``, ``k >= 2``:
        ``(heading, length in [0, 1] (clipped), ignored ...)`` (the maze with more to control).
      params: the maze.
    Returns:
      ``(next_state float32[2], reward float32[], done bool[])``.
    """
    action = jnp.reshape(jnp.asarray(action, jnp.float32), (-1,))
    heading = action[0]
    if action.shape[0] >= 2:  # a non-finite length is a forbidden move (NaN target)
        length = jnp.where(jnp.isfinite(action[1]), jnp.clip(action[1], 0.0, 1.0), jnp.nan)
    else:
        length = jnp.float32(1.0)
    noise_xy = params.noise * jax.random.normal(key, (2,), jnp.float32)
    target = state + params.step * length * _heading_vector(heading) + noise_xy
    return resolve_move(state, target, params)


step_batch = jax.vmap(step, in_axes=(0, 0, 0, None))
"""``step`` over a batch: keys [m], states float32[m, 2], actions float32[m] or [m, k]."""


def action_bounds(n_actions: int) -> tuple[list[float], list[float]]:
    """``(low, high)`` of an action of ``n_actions`` components: the heading in ``[0, 360]``,
    the others (length, then the ignored ones) in ``[0, 1]``."""
    if isinstance(n_actions, bool) or not isinstance(n_actions, (int, np.integer)) or n_actions < 1:
        raise ValueError(f"n_actions must be an int >= 1, got {n_actions!r}")
    return [0.0] * n_actions, [360.0] + [1.0] * (int(n_actions) - 1)


def sample_free_positions(key, params: MazeParams, n: int):
    """``float32[n, 2]`` i.i.d. uniform free positions (vectorized rejection in a while_loop)."""
    free_fn = jax.vmap(is_free, in_axes=(0, None))

    def cond(carry):
        return ~jnp.all(carry[2])

    def body(carry):
        key, pos, ok = carry
        key, sub = jax.random.split(key)
        cand = jax.random.uniform(sub, (n, 2), jnp.float32)
        pos = jnp.where(ok[:, None], pos, cand)
        return key, pos, free_fn(pos, params)

    init = (key, jnp.zeros((n, 2), jnp.float32), jnp.zeros((n,), bool))
    return jax.lax.while_loop(cond, body, init)[1]


def reset(key, params: MazeParams):
    """Initial state: a uniformly random free position, float32[2]."""
    return sample_free_positions(key, params, 1)[0]


reset_batch = jax.vmap(reset, in_axes=(0, None))
"""``reset`` over keys [m] -> float32[m, 2]."""


class RandomTransitions(NamedTuple):
    """Transitions of the fully randomized exploration policy (paper section 4)."""

    pos: jax.Array  # float32[n, 2]
    action: jax.Array  # float32[n, k] heading in degrees in [0, 360) (then k - 1 in [0, 1])
    reward: jax.Array  # float32[n]
    next_pos: jax.Array  # float32[n, 2]
    done: jax.Array  # bool[n]


@functools.partial(jax.jit, static_argnames=("n",))
def collect_random(key, params: MazeParams, n: int) -> RandomTransitions:
    """``n`` independent transitions from uniform free positions with uniform headings (one jit)."""
    k_pos, k_act, k_step = jax.random.split(key, 3)
    pos = sample_free_positions(k_pos, params, n)
    heading = jax.random.uniform(k_act, (n,), jnp.float32, 0.0, 360.0)
    next_pos, reward, done = step_batch(jax.random.split(k_step, n), pos, heading, params)
    return RandomTransitions(pos, heading[:, None], reward, next_pos, done)


@functools.partial(jax.jit, static_argnames=("n", "n_actions"))
def collect_random_actions(key, params: MazeParams, n: int, n_actions: int) -> RandomTransitions:
    """``collect_random`` with ``n_actions`` action components (one jit): the same starts,
    headings and noise as ``collect_random(key, params, n)``, and the other components
    uniform in ``[0, 1]`` (the length, then the ignored ones). ``n_actions = 1`` is
    ``collect_random``; ``action`` is ``float32[n, n_actions]``."""
    if n_actions == 1:
        return collect_random(key, params, n)
    k_pos, k_act, k_step = jax.random.split(key, 3)
    pos = sample_free_positions(k_pos, params, n)
    heading = jax.random.uniform(k_act, (n,), jnp.float32, 0.0, 360.0)
    rest = jax.random.uniform(jax.random.fold_in(k_act, 1), (n, n_actions - 1), jnp.float32)
    action = jnp.concatenate([heading[:, None], rest], axis=1)
    next_pos, reward, done = step_batch(jax.random.split(k_step, n), pos, action, params)
    return RandomTransitions(pos, action, reward, next_pos, done)


def collect_discrete(key, params: MazeParams, n: int, headings: tuple[float, ...]):
    """``n`` random transitions whose heading is drawn uniformly from ``headings`` (degrees):
    the discrete-action version of the task (RLVC); :func:`collect_discrete_actions` with the
    headings as the table's rows.

    Returns ``(pos f32[n,2], action int32[n], reward f32[n], next_pos f32[n,2], done bool[n])``,
    ``action`` the index of the heading in ``headings``.
    """
    return collect_discrete_actions(key, params, n, np.asarray(headings, np.float32)[:, None])


@functools.partial(jax.jit, static_argnames=("n",))
def collect_discrete_actions(key, params: MazeParams, n: int, table):
    """``n`` random transitions whose action is a uniform row of ``table float32[m, k]``
    (``(heading, length, ignored ...)``, as ``collect_random_actions`` takes them); ``action``
    is the row's index (``int32[n]``)."""
    table = jnp.asarray(table, jnp.float32)
    k_pos, k_act, k_step = jax.random.split(key, 3)
    pos = sample_free_positions(k_pos, params, n)
    action = jax.random.randint(k_act, (n,), 0, table.shape[0], jnp.int32)
    next_pos, reward, done = step_batch(jax.random.split(k_step, n), pos, table[action], params)
    return pos, action, reward, next_pos, done


@functools.partial(jax.jit, static_argnames=("policy", "n", "episode_length"))
def collect_policy(
    key, params: MazeParams, policy: Callable, n: int, epsilon=0.1, episode_length: int = 20
) -> RandomTransitions:
    """``n`` transitions of an epsilon-greedy version of ``policy`` (one jit; closed-loop
    refinement of the database).

    ``ceil(n / episode_length)`` walkers start at uniform free positions and move
    ``episode_length`` times: with probability ``epsilon`` a uniform heading, else
    ``policy(positions)`` (jittable ``float32[m, 2] -> float32[m]`` degrees, static: pass the
    same object to reuse the compilation); a walker that enters an exit restarts at a new free
    position. The first ``n`` transitions, walker by walker, are returned; headings are
    reduced to ``[0, 360)``.
    """
    walkers = -(-n // episode_length)
    k_start, k_scan = jax.random.split(key)
    start = sample_free_positions(k_start, params, walkers)

    def body(pos, k):
        k_eps, k_head, k_step, k_reset = jax.random.split(k, 4)
        greedy = jnp.asarray(policy(pos), jnp.float32).reshape(walkers)
        explore = jax.random.uniform(k_eps, (walkers,)) < epsilon
        uniform = jax.random.uniform(k_head, (walkers,), jnp.float32, 0.0, 360.0)
        heading = jnp.mod(jnp.where(explore, uniform, greedy), 360.0)
        next_pos, reward, done = step_batch(jax.random.split(k_step, walkers), pos, heading,
                                            params)  # fmt: skip
        fresh = sample_free_positions(k_reset, params, walkers)
        return jnp.where(done[:, None], fresh, next_pos), (pos, heading, reward, next_pos, done)

    _, out = jax.lax.scan(body, start, jax.random.split(k_scan, episode_length))
    # [L, W, ...] -> walker-major [W * L, ...], the first n
    pos, heading, reward, next_pos, done = (
        jnp.swapaxes(x, 0, 1).reshape(walkers * episode_length, *x.shape[2:])[:n] for x in out
    )
    return RandomTransitions(pos, heading[:, None], reward, next_pos, done)


# --------------------------------------------------------------------------------------------
# Closed-loop episodes.


class RolloutResult(NamedTuple):
    """Per-episode outcome of ``rollout``."""

    discounted_return: jax.Array  # float32[m]  sum_t gamma^t r_{t+1}
    success: jax.Array  # bool[m]  an exit was entered within the horizon
    steps: jax.Array  # int32[m]  moves until the exit was entered, NOT_REACHED (-1) otherwise
    trajectory: jax.Array | None  # float32[horizon + 1, m, 2] positions, or None


def random_policy(positions, key):
    """Uniformly random headings float32[m] for positions float32[m, 2] (use policy_takes_key)."""
    return jax.random.uniform(key, positions.shape[:1], jnp.float32, 0.0, 360.0)


@functools.partial(
    jax.jit, static_argnames=("policy", "horizon", "gamma", "policy_takes_key", "trajectory")
)
def rollout(
    key,
    params: MazeParams,
    policy: Callable,
    starts,
    horizon: int,
    gamma: float = GAMMA,
    policy_takes_key: bool = False,
    trajectory: bool = False,
) -> RolloutResult:
    """Run ``m`` closed-loop episodes of at most ``horizon`` moves with ``lax.scan``.

    Args:
      key: PRNG key (noise, and the policy's key if ``policy_takes_key``).
      params: the maze.
      policy: jittable ``positions float32[m, 2] -> headings float32[m]`` (degrees), or
        ``(positions, key) -> headings`` when ``policy_takes_key``; or actions
        ``float32[m, k]`` of ``k`` components (see ``step``). It is a static argument:
        pass the same function object every call, or the rollout recompiles.
      starts: float32[m, 2] start positions.
      horizon: number of moves (static).
      gamma: discount (static).
      trajectory: also return every position (finished episodes stay frozen at their exit point).
    Returns:
      ``RolloutResult``. Episodes that entered an exit are frozen: no more moves, no more reward.
    """
    m = starts.shape[0]

    def body(carry, t):
        key, pos, done, ret, steps, discount = carry
        key, k_pol, k_step = jax.random.split(key, 3)
        action = policy(pos, k_pol) if policy_takes_key else policy(pos)
        action = jnp.reshape(action, (m, -1)).astype(jnp.float32)
        next_pos, reward, exited = step_batch(jax.random.split(k_step, m), pos, action, params)
        active = ~done
        pos = jnp.where(active[:, None], next_pos, pos)
        ret = ret + jnp.where(active, discount * reward, 0.0)
        newly = active & exited
        steps = jnp.where(newly, t + 1, steps)
        done = done | newly
        return (key, pos, done, ret, steps, discount * gamma), pos

    starts = jnp.asarray(starts, jnp.float32)
    init = (
        key,
        starts,
        jnp.zeros((m,), bool),
        jnp.zeros((m,), jnp.float32),
        jnp.full((m,), NOT_REACHED, jnp.int32),
        jnp.float32(1.0),
    )
    (_, _, done, ret, steps, _), path = jax.lax.scan(body, init, jnp.arange(horizon))
    traj = jnp.concatenate([starts[None], path], axis=0) if trajectory else None
    return RolloutResult(ret, done, steps, traj)
