"""Ground truth for the maze: the paper's Fig. 3a grid and a fine reference for the continuous task.

Grid convention (both solvers): value arrays are indexed ``values[iy, ix]`` with ``iy`` counting
*upwards* from ``y = 0`` (draw them with ``imshow(origin="lower", extent=(0, 1, 0, 1))``). Cell
``(iy, ix)`` of an ``n x n`` grid has its centre at ``((ix + 0.5) / n, (iy + 0.5) / n)``.

1. ``grid_value_iteration`` (Fig. 3a): the 50 x 50 cell centres, 4 deterministic actions
   ``0 = right (0 deg), 1 = up (90), 2 = left (180), 3 = down (270)``; a move goes to the
   neighbouring cell centre (one cell = ``1 / n``, 0.02 for n = 50) and is blocked (agent stays,
   reward 0) when it leaves the grid or the closed segment between the two centres touches a wall
   (same ``segments_intersect`` as the simulator). A cell whose centre lies in a closed exit box is
   an *exit cell*: terminal, value 0; moving into one earns 100. ``V = max_a r + gamma V'``.
   A cell whose centre lies exactly on a wall cannot move at all (value 0); the shipped layouts
   keep walls off the grid centres.

2. ``fine_reference`` (continuous task): ``grid x grid`` cell centres (default 100 x 100), ``K``
   headings ``360 k / K`` (default 64), ``S`` fixed antithetic noise samples (default 16, the same
   for every point and heading) pushed through the simulator's own ``resolve_move``. ``V`` at an
   arbitrary position is the bilinear interpolation of the grid values (clamped to the outermost
   centres). Value iteration ``V(p) = max_k mean_s [r + gamma (1 - done) V(next)]`` runs at every
   grid point, exit interiors included (from there, staying inside an exit box re-enters it and
   earns 100, so ``V ~ 100`` there: a smooth continuation for the interpolation). The interpolation
   is wall-aware: a grid corner hidden from the position by a wall gets weight 0 (the others are
   renormalized), so values do not leak through walls.
   The reference policy picks, at a position, the heading with the largest bilinearly interpolated
   ``Q`` among those whose noise-free move is allowed (so it never pushes into a wall forever).
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ... import fixed_point
from ...cache import cache_dir
from ...fixed_point import iterate
from ...io import write_npz
from . import dynamics
from .dynamics import EXIT_REWARD, GAMMA, MazeParams, resolve_move, segments_intersect

__all__ = [
    "GRID_HEADINGS",
    "GridValues",
    "grid_value_iteration",
    "FineReference",
    "fine_reference",
    "grid_centres",
]

GRID_HEADINGS = (0.0, 90.0, 180.0, 270.0)
"""Headings (degrees) of the grid actions 0..3: right, up, left, down."""


def grid_centres(n: int):
    """float32[n, n, 2] cell centres ``(x, y)``, indexed ``[iy, ix]`` (``iy`` upwards)."""
    c = (jnp.arange(n, dtype=jnp.float32) + 0.5) / n
    xx, yy = jnp.meshgrid(c, c, indexing="xy")  # xx[iy, ix] = c[ix]
    return jnp.stack([xx, yy], axis=-1)


def _in_boxes_many(points, boxes):
    """bool[...]: points float32[..., 2] inside at least one closed box of [E, 4]."""
    x, y = points[..., 0:1], points[..., 1:2]  # [..., 1]
    shape = (1,) * (points.ndim - 1) + (boxes.shape[0],)
    b = [jnp.reshape(boxes[:, i], shape) for i in range(4)]
    return jnp.any((b[0] <= x) & (x <= b[2]) & (b[1] <= y) & (y <= b[3]), axis=-1)


# --------------------------------------------------------------------------------------------
# 1. Fig. 3a: 50 x 50 grid, 4 deterministic actions.


class GridValues(NamedTuple):
    """Solution of the discretized task (Fig. 3a)."""

    values: jax.Array  # float32[n, n]  V[iy, ix]; 0 on exit cells (terminal)
    policy: jax.Array  # int32[n, n]  greedy action 0..3 (GRID_HEADINGS); meaningless on exits
    is_exit: jax.Array  # bool[n, n]  centre inside an exit box
    iterations: jax.Array  # int32[]  sweeps until convergence


@functools.partial(jax.jit, static_argnames=("n", "gamma", "tol", "max_iters"))
def grid_value_iteration(
    params: MazeParams,
    n: int = 50,
    gamma: float = GAMMA,
    tol: float = 1e-4,
    max_iters: int = 2000,
) -> GridValues:
    """Value iteration on the ``n x n`` grid of cell centres with 4 actions (paper Fig. 3a)."""
    centres = grid_centres(n).reshape(n * n, 2)  # [N, 2], flat index iy * n + ix
    iy, ix = jnp.divmod(jnp.arange(n * n), n)
    dix = jnp.array([1, 0, -1, 0])
    diy = jnp.array([0, 1, 0, -1])
    nix, niy = ix[:, None] + dix[None, :], iy[:, None] + diy[None, :]  # [N, 4]
    on_grid = (nix >= 0) & (nix < n) & (niy >= 0) & (niy < n)
    nidx = jnp.clip(niy, 0, n - 1) * n + jnp.clip(nix, 0, n - 1)  # [N, 4]
    p = jnp.broadcast_to(centres[:, None, None, :], (n * n, 4, 1, 2))
    q = centres[nidx][:, :, None, :]  # [N, 4, 1, 2]
    w = params.walls[None, None, :, :]  # [1, 1, W, 4]
    hit = jnp.any(segments_intersect(p, q, w[..., :2], w[..., 2:]), axis=-1)  # [N, 4]
    allowed = on_grid & ~hit
    next_idx = jnp.where(allowed, nidx, jnp.arange(n * n)[:, None])  # [N, 4]
    is_exit = _in_boxes_many(centres, params.exits)  # [N]
    enters = allowed & is_exit[next_idx]  # [N, 4]

    def backup(v):
        q_sa = jnp.where(enters, jnp.float32(EXIT_REWARD), gamma * v[next_idx])
        return jnp.where(is_exit, 0.0, jnp.max(q_sa, axis=1)), q_sa

    v0 = jnp.zeros((n * n,), jnp.float32)
    v, it, _ = iterate(lambda v: backup(v)[0], v0, tol, max_iters)
    _, q_sa = backup(v)
    policy = jnp.argmax(q_sa, axis=1).astype(jnp.int32)
    return GridValues(v.reshape(n, n), policy.reshape(n, n), is_exit.reshape(n, n), it)


# --------------------------------------------------------------------------------------------
# 2. Fine reference for the continuous task.


def _bilinear_corners(points, g: int):
    """Lower-left flat index int32[...] and fractions fx, fy float32[...] for points [..., 2].

    Grid points are the ``g x g`` cell centres; positions outside ``[0.5/g, 1 - 0.5/g]`` clamp.
    """
    u = jnp.clip(points * g - 0.5, 0.0, g - 1.0)  # [..., 2] in grid units
    i0 = jnp.clip(jnp.floor(u), 0, g - 2).astype(jnp.int32)
    f = u - i0.astype(jnp.float32)
    return i0[..., 1] * g + i0[..., 0], f[..., 0], f[..., 1]


_CORNER_OFFSETS = (0, 1, 0, 1), (0, 0, 1, 1)  # (dx, dy) of the 4 corners, lower-left first


def _corner_weights(points, g: int, walls):
    """Wall-aware bilinear weights: corners int32[..., 4] (flat) and weights float32[..., 4].

    Plain bilinear weights, except that a corner hidden from the point (the closed segment from the
    point to that grid point touches a wall) gets weight 0 and the rest are renormalized, so values
    do not leak through walls. If every corner is hidden, the plain weights are used.
    """
    idx, fx, fy = _bilinear_corners(points, g)
    lead = (1,) * (points.ndim - 1)
    dx = jnp.array(_CORNER_OFFSETS[0], jnp.int32).reshape(lead + (4,))
    dy = jnp.array(_CORNER_OFFSETS[1], jnp.int32).reshape(lead + (4,))
    corners = idx[..., None] + dy * g + dx  # [..., 4]
    wx = jnp.where(dx == 1, fx[..., None], 1.0 - fx[..., None])
    wy = jnp.where(dy == 1, fy[..., None], 1.0 - fy[..., None])
    plain = wx * wy  # [..., 4]
    cy, cx = jnp.divmod(corners, g)
    corner_pos = (jnp.stack([cx, cy], axis=-1).astype(jnp.float32) + 0.5) / g  # [..., 4, 2]
    p = points[..., None, None, :]  # [..., 1, 1, 2]
    q = corner_pos[..., None, :]  # [..., 4, 1, 2]
    w = jnp.reshape(walls, lead + (1,) + walls.shape)  # [..., 1, W, 4]
    hidden = jnp.any(segments_intersect(p, q, w[..., :2], w[..., 2:]), axis=-1)  # [..., 4]
    visible = jnp.where(hidden, 0.0, plain)
    total = jnp.sum(visible, axis=-1, keepdims=True)
    weights = jnp.where(total > 0, visible / jnp.where(total > 0, total, 1.0), plain)
    return corners, weights


def _interp(table, corners, weights):
    """Interpolate ``table [G*G, ...]`` at ``corners int32[..., 4]`` with ``weights [..., 4]``."""
    extra = (1,) * (table.ndim - 1)
    out = 0.0
    for c in range(4):
        w = weights[..., c]
        out = out + w.reshape(w.shape + extra) * table[corners[..., c]]
    return out


def _heading_vectors(k: int):
    """float32[K] headings (degrees) and float32[K, 2] unit vectors."""
    headings = jnp.arange(k, dtype=jnp.float32) * (360.0 / k)
    rad = jnp.deg2rad(headings)
    return headings, jnp.stack([jnp.cos(rad), jnp.sin(rad)], axis=-1)


def _noise_samples(seed: int, s: int, sd):
    """float32[S, 2] antithetic Gaussian samples (mean exactly zero) scaled by ``sd``."""
    half = jax.random.normal(jax.random.PRNGKey(seed), ((s + 1) // 2, 2), jnp.float32)
    return sd * jnp.concatenate([half, -half], axis=0)[:s]


@functools.partial(
    jax.jit, static_argnames=("grid", "headings", "samples", "gamma", "tol", "max_iters", "seed")
)
def _solve_fine(params, grid, headings, samples, gamma, tol, max_iters, seed):
    """Returns V float32[G*G], Q float32[G*G, K], iterations int32[]."""
    g, k = grid, headings
    points = grid_centres(g).reshape(g * g, 2)  # [P, 2]
    _, dirs = _heading_vectors(k)  # [K, 2]
    noise = _noise_samples(seed, samples, params.noise)  # [S, 2]
    move = params.step * dirs[:, None, :] + noise[None, :, :]  # [K, S, 2]

    resolve_ps = jax.vmap(jax.vmap(resolve_move, (None, 0, None)), (0, 0, None))  # [P, S]

    def per_heading(move_k):  # move_k [S, 2] -> tables for one heading, [P, S]
        targets = points[:, None, :] + move_k[None, :, :]  # [P, S, 2]
        nxt, reward, done = resolve_ps(points, targets, params)
        corners, weights = _corner_weights(nxt, g, params.walls)  # [P, S, 4]
        cont = jnp.where(done, 0.0, gamma / samples)[..., None]  # [P, S, 1]
        return corners, weights * cont, jnp.mean(reward, axis=1)

    # corners int32[K, P, S, 4], weights float32[K, P, S, 4] (discount folded in), r_mean [K, P]
    corners, weights, r_mean = jax.lax.map(per_heading, move)

    def q_of(v):
        return r_mean + jnp.sum(_interp(v, corners, weights), axis=2)  # [K, P]

    v0 = jnp.zeros((g * g,), jnp.float32)
    v, it, _ = iterate(lambda v: jnp.max(q_of(v), axis=0), v0, tol, max_iters)
    return v, q_of(v).T, it


def _value_at(v_flat, g, walls, positions):
    corners, weights = _corner_weights(positions, g, walls)
    return _interp(v_flat, corners, weights)


def _greedy_heading(q_flat, headings, params, g, positions):
    """float32[m] heading of largest interpolated Q among allowed noise-free moves."""
    corners, weights = _corner_weights(positions, g, params.walls)
    q = _interp(q_flat, corners, weights)  # [m, K]
    _, dirs = _heading_vectors(headings.shape[0])
    targets = positions[:, None, :] + params.step * dirs[None, :, :]  # [m, K, 2]
    resolve_mk = jax.vmap(jax.vmap(resolve_move, (None, 0, None)), (0, 0, None))
    nxt, _, done = resolve_mk(positions, targets, params)
    allowed = done | jnp.any(nxt != positions[:, None, :], axis=-1)  # [m, K]
    best = jnp.argmax(jnp.where(allowed, q, -jnp.inf), axis=1)
    return headings[best]


def _q_at(v_flat, params, g, noise, gamma, positions, headings):
    """float32[m] one-step ``Q(p, h) = mean_s [r + gamma (1 - done) V(next)]`` at arbitrary
    positions and headings, with the solver's noise samples and its interpolated ``V``."""
    rad = jnp.deg2rad(headings)
    dirs = jnp.stack([jnp.cos(rad), jnp.sin(rad)], axis=-1)  # [m, 2]
    targets = positions[:, None, :] + params.step * dirs[:, None, :] + noise[None]  # [m, S, 2]
    resolve_ms = jax.vmap(jax.vmap(resolve_move, (None, 0, None)), (0, 0, None))
    nxt, reward, done = resolve_ms(positions, targets, params)
    m, s = reward.shape
    v = _value_at(v_flat, g, params.walls, nxt.reshape(m * s, 2)).reshape(m, s)
    return jnp.mean(reward + jnp.where(done, 0.0, gamma * v), axis=1)


@dataclass(frozen=True, eq=False)
class FineReference:
    """Solved fine reference. ``policy`` and ``value_at`` are jittable, hashable closures.

    ``policy(positions float32[m, 2]) -> float32[m]`` headings (degrees), for ``rollout``;
    ``value_at(positions float32[m, 2]) -> float32[m]`` interpolated ``V``;
    ``q_at(positions float32[m, 2], headings float32[m]) -> float32[m]`` the one-step ``Q`` of
    any heading (degrees) from the interpolated ``V``, with the solver's noise samples.
    """

    values: jax.Array  # float32[G, G]  V[iy, ix] at the cell centres
    q: jax.Array  # float32[G, G, K]
    headings: jax.Array  # float32[K] degrees
    iterations: int
    policy: Callable
    value_at: Callable
    q_at: Callable


_FINE_CACHE: dict = {}


def _solution_key(key) -> str:
    """A file name's key for a solve: its arguments and the source of the code that solves it
    (a changed solver or simulator never reads an old solution)."""
    h = hashlib.sha256()
    for part in key[0]:
        h.update(part)
    h.update(json.dumps([float(x) for x in key[1:]]).encode())
    for module in (__file__, dynamics.__file__, fixed_point.__file__):
        h.update(Path(module).read_bytes())
    return h.hexdigest()[:32]


def _load_solution(path: Path, g: int, k: int):
    """``(v, q, iterations)`` stored at ``path``, or None if it is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            v, q, it = z["v"], z["q"], int(z["iterations"])
    except Exception:  # missing, corrupt, truncated or foreign: solve again
        return None
    if v.shape != (g * g,) or q.shape != (g * g, k) or not v.dtype == q.dtype == np.float32:
        return None
    return jnp.asarray(v), jnp.asarray(q), it


def _solve_cached(params, grid, headings, samples, gamma, tol, max_iters, seed, key, cache):
    """:func:`_solve_fine`, read from or written to ``fine_<key>.npz`` in the cache folder
    (``cache``: True = :func:`rljc_jax.cache.cache_dir`, a path = that folder, False = none).
    A cache that cannot be written is skipped."""
    path = None
    if cache is not False:
        folder = cache_dir() if cache is True else Path(cache)
        path = folder / f"fine_{_solution_key(key)}.npz"
        found = _load_solution(path, grid, headings)
        if found is not None:
            return found
    v, q, it = _solve_fine(params, grid, headings, samples, gamma, tol, max_iters, seed)
    if path is not None:
        try:
            write_npz(path, v=np.asarray(v), q=np.asarray(q), iterations=np.asarray(it))
        except OSError:
            pass
    return v, q, int(it)


def params_key(params: MazeParams):
    return tuple(
        np.asarray(x, np.float32).tobytes()
        for x in (params.walls, params.exits, params.step, params.noise)
    )


def fine_reference(
    params: MazeParams,
    grid: int = 100,
    headings: int = 64,
    samples: int = 16,
    gamma: float = GAMMA,
    tol: float = 1e-3,
    max_iters: int = 1000,
    seed: int = 0,
    *,
    cache: bool | str | Path = True,
) -> FineReference:
    """Solve the continuous task on a fine grid (see module docstring); cached per arguments
    in memory and on disk.

    Args:
      grid: ``G``, grid points per axis (cell centres). headings: ``K``. samples: ``S`` noise
      samples per heading. tol: stop when ``max |V_new - V| < tol``. seed: of the noise samples.
      cache: the solution's file ``fine_<key>.npz``: True = in :func:`rljc_jax.cache.cache_dir`,
        a path = in that folder, False = solve without one. The key hashes the arguments and the
        source of the solver, the simulator and the fixed-point loop, so a changed solver
        solves again; an unreadable file is solved again and overwritten.
    """
    if grid < 2 or headings < 4 or samples < 1:
        raise ValueError("fine_reference needs grid >= 2, headings >= 4, samples >= 1")
    key = (params_key(params), grid, headings, samples, gamma, tol, max_iters, seed)
    if key in _FINE_CACHE:
        return _FINE_CACHE[key]
    v, q, it = _solve_cached(params, grid, headings, samples, gamma, tol, max_iters, seed, key,
                             cache)  # fmt: skip
    heading_values, _ = _heading_vectors(headings)

    def value_at(positions):
        return _value_at(v, grid, params.walls, positions)

    def policy(positions):
        return _greedy_heading(q, heading_values, params, grid, positions)

    noise = _noise_samples(seed, samples, params.noise)

    def q_at(positions, headings):
        return _q_at(v, params, grid, noise, gamma, positions, headings)

    ref = FineReference(
        values=v.reshape(grid, grid),
        q=q.reshape(grid, grid, headings),
        headings=heading_values,
        iterations=int(it),
        policy=jax.jit(policy),
        value_at=jax.jit(value_at),
        q_at=jax.jit(q_at),
    )
    _FINE_CACHE[key] = ref
    return ref
