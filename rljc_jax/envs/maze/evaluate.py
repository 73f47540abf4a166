"""Closed-loop evaluation of a maze policy against the random and the fine-reference policies.

``evaluate(policy)`` runs ``n_starts`` episodes (default 1000) from a fixed, seeded set of uniform
free start positions, with the same rollout key for every policy (common random numbers), and
reports:

- ``J``: mean discounted return ``sum_t gamma^t r_{t+1}`` (``gamma = 0.9``);
- ``success_rate``: fraction of episodes that entered an exit within ``horizon`` moves;
- ``mean_steps``: mean number of moves to the exit, over successful episodes (NaN if none);
- ``score = (J - J_random) / (J_reference - J_random)``: 0 for uniformly random headings, 1 for
  the fine reference policy (``ground_truth.fine_reference``), on the same starts.

``policy_agreement(policy)`` is the open-loop check of the paper's Fig. 2b ("the correct action
at most locations"): at the free centres of a regular ``25 x 25`` grid, the fraction where the
greedy heading loses at most one step against the fine reference,
``Q_ref(p, pi(p)) >= gamma * V_ref(p)``.

``failure_ends(policy)`` replays the same episodes and says where the failed ones end and
whether they ended *blocked* (moved less than ``blocked_distance`` in their last
``blocked_moves`` moves, i.e. pushing into a wall): the measurement of
``docs/studies/forests.md`` (what holds the visual forest under the 40k targets).

The random and reference numbers are cached in memory per (maze, seed, n_starts, horizon, gamma,
reference settings), so repeated calls only roll out the policy under test.

Measured on ``paper_maze()`` (seed 0, 1000 starts, horizon 100, reference 100 x 100 x 64 x 16):
the reference reaches an exit from every start (success rate 1.0, J = 34.26, 13.19 moves on
average) while uniformly random headings reach one in 14.4 % of episodes (J = 3.16, 38.8 moves).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import numpy as np

from .dynamics import (
    GAMMA,
    MazeParams,
    is_free,
    paper_maze,
    random_policy,
    rollout,
    sample_free_positions,
)
from .ground_truth import fine_reference, grid_centres, params_key

__all__ = [
    "ReferenceSettings",
    "EpisodeStats",
    "EvalResult",
    "evaluate",
    "baselines",
    "policy_agreement",
    "policy_points",
    "failure_ends",
    "wall_distance",
]


@dataclass(frozen=True)
class ReferenceSettings:
    """Resolution of the fine reference used for the normalized score."""

    grid: int = 100
    """Grid points per axis."""
    headings: int = 64
    """Number of headings."""
    samples: int = 16
    """Noise samples per heading."""


@dataclass(frozen=True)
class EpisodeStats:
    """Summary of a batch of episodes."""

    J: float
    """Mean discounted return."""
    success_rate: float
    """Fraction of episodes that reached an exit within the horizon."""
    mean_steps: float
    """Mean moves to the exit over successful episodes (NaN if none)."""


@dataclass(frozen=True)
class EvalResult:
    """Result of ``evaluate``: the policy's numbers, its normalized score and the baselines."""

    J: float
    success_rate: float
    mean_steps: float
    score: float
    """``(J - J_random) / (J_reference - J_random)``."""
    random: EpisodeStats
    reference: EpisodeStats
    n_starts: int
    horizon: int
    seed: int

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


_BASELINE_CACHE: dict = {}


_EVAL_STREAM = 0x6576616C  # "eval": keeps evaluation keys apart from data-collection keys


@functools.partial(jax.jit, static_argnames=("n_starts",))
def _starts_and_key(params: MazeParams, n_starts: int, seed):
    """Fixed start positions and rollout key of an evaluation (compiled once per size).

    The keys come from ``fold_in(PRNGKey(seed), "eval")``, so an evaluation never reuses the
    random numbers that ``collect_random(PRNGKey(seed), ...)`` drew for the training data.
    """
    k_starts, k_roll = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), _EVAL_STREAM))
    return sample_free_positions(k_starts, params, n_starts), k_roll


def _stats(result) -> EpisodeStats:
    ret = np.asarray(result.discounted_return, np.float64)
    success = np.asarray(result.success)
    steps = np.asarray(result.steps)
    mean_steps = float(steps[success].mean()) if success.any() else math.nan
    return EpisodeStats(float(ret.mean()), float(success.mean()), mean_steps)


def baselines(
    params: MazeParams,
    n_starts: int = 1000,
    horizon: int = 100,
    seed: int = 0,
    gamma: float = GAMMA,
    reference: ReferenceSettings = ReferenceSettings(),  # noqa: B008 (frozen, immutable)
) -> tuple[EpisodeStats, EpisodeStats]:
    """``(random, reference)`` episode statistics on the evaluation starts (cached)."""
    key = (params_key(params), n_starts, horizon, seed, gamma, reference)
    if key not in _BASELINE_CACHE:
        starts, rkey = _starts_and_key(params, n_starts, seed)
        ref = fine_reference(
            params, grid=reference.grid, headings=reference.headings, samples=reference.samples,
            gamma=gamma,
        )  # fmt: skip
        rnd = rollout(rkey, params, random_policy, starts, horizon, gamma, policy_takes_key=True)
        best = rollout(rkey, params, ref.policy, starts, horizon, gamma)
        _BASELINE_CACHE[key] = (_stats(rnd), _stats(best))
    return _BASELINE_CACHE[key]


def evaluate(
    policy: Callable,
    params: MazeParams | None = None,
    n_starts: int = 1000,
    horizon: int = 100,
    seed: int = 0,
    gamma: float = GAMMA,
    policy_takes_key: bool = False,
    reference: ReferenceSettings = ReferenceSettings(),  # noqa: B008 (frozen, immutable)
) -> EvalResult:
    """Evaluate ``policy`` in closed loop (see module docstring).

    Args:
      policy: jittable ``positions float32[m, 2] -> headings float32[m]`` (degrees), or
        ``(positions, key) -> headings`` with ``policy_takes_key=True``. Reuse the same function
        object across calls to avoid recompiling.
      params: the maze (default ``paper_maze()``).
      n_starts: number of fixed start positions (uniform free positions drawn from ``seed``).
      horizon: maximum moves per episode.
      seed: seeds the start positions and the rollout noise (shared with the baselines).
      reference: resolution of the fine reference policy.
    Returns:
      ``EvalResult``.
    """
    if params is None:
        params = paper_maze()
    if n_starts < 1 or horizon < 1:
        raise ValueError("evaluate needs n_starts >= 1 and horizon >= 1")
    random_stats, reference_stats = baselines(params, n_starts, horizon, seed, gamma, reference)
    starts, rkey = _starts_and_key(params, n_starts, seed)
    result = rollout(
        rkey, params, policy, starts, horizon, gamma, policy_takes_key=policy_takes_key
    )
    stats = _stats(result)
    span = reference_stats.J - random_stats.J
    score = (stats.J - random_stats.J) / span if span != 0 else math.nan
    return EvalResult(
        J=stats.J,
        success_rate=stats.success_rate,
        mean_steps=stats.mean_steps,
        score=float(score),
        random=random_stats,
        reference=reference_stats,
        n_starts=n_starts,
        horizon=horizon,
        seed=seed,
    )


def policy_points(params: MazeParams, n: int = 25) -> np.ndarray:
    """Free cell centres of an ``n x n`` grid, ``float32[m, 2]`` (the arrows of Fig. 2b)."""
    centres = grid_centres(n).reshape(-1, 2)
    free = np.asarray(jax.vmap(is_free, in_axes=(0, None))(centres, params))
    return np.asarray(centres)[free]


def policy_agreement(
    policy: Callable,
    params: MazeParams | None = None,
    gamma: float = GAMMA,
    n: int = 25,
    reference: ReferenceSettings = ReferenceSettings(),  # noqa: B008 (frozen, immutable)
) -> float:
    """Fraction of the free ``n x n`` grid centres where ``policy``'s heading loses at most one
    step: ``Q_ref(p, pi(p)) >= gamma * V_ref(p)`` (see the module docstring).

    ``policy``: ``positions float32[m, 2] -> headings float32[m]`` (degrees), as for
    :func:`evaluate`.
    """
    params = paper_maze() if params is None else params
    ref = fine_reference(
        params, grid=reference.grid, headings=reference.headings, samples=reference.samples,
        gamma=gamma,
    )  # fmt: skip
    points = jax.numpy.asarray(policy_points(params, n))
    heading = jax.numpy.asarray(policy(points), jax.numpy.float32).reshape(-1)
    q = np.asarray(ref.q_at(points, heading))
    v = np.asarray(ref.value_at(points))
    return float(np.mean(q >= gamma * v))


def failure_ends(
    policy: Callable,
    params: MazeParams | None = None,
    n_starts: int = 1000,
    horizon: int = 100,
    seed: int = 0,
    gamma: float = GAMMA,
    blocked_moves: int = 10,
    blocked_distance: float = 0.03,
) -> dict:
    """The episodes of :func:`evaluate` (same starts, same rollout key) that reach no exit.

    Returns ``{"index": int[f], "end": float32[f, 2], "blocked": bool[f],
    "wall_distance": float32[f]}``: each failed episode's index among the starts, its last
    position, whether it moved less than ``blocked_distance`` over its last ``blocked_moves``
    moves, and the distance from its last position to the nearest wall
    (:func:`wall_distance`).
    """
    params = paper_maze() if params is None else params
    if not 1 <= blocked_moves <= horizon:
        raise ValueError(f"failure_ends: blocked_moves must lie in [1, horizon], got "
                         f"{blocked_moves}")  # fmt: skip
    starts, rkey = _starts_and_key(params, n_starts, seed)
    result = rollout(rkey, params, policy, starts, horizon, gamma, trajectory=True)
    traj = np.asarray(result.trajectory)  # [horizon + 1, m, 2]
    index = np.flatnonzero(~np.asarray(result.success))
    end = traj[-1, index]
    moved = np.linalg.norm(end - traj[-1 - blocked_moves, index], axis=1)
    return {"index": index, "end": end, "blocked": moved < blocked_distance,
            "wall_distance": wall_distance(params, end)}  # fmt: skip


_BORDER = np.array([[0, 0, 1, 0], [1, 0, 1, 1], [1, 1, 0, 1], [0, 1, 0, 0]], np.float64)


def wall_distance(params: MazeParams, positions) -> np.ndarray:
    """``float32[m]``: the Euclidean distance from each position ``float32[m, 2]`` to the
    nearest thing that blocks a move: a wall segment of ``params`` or a side of the unit
    square."""
    p = np.asarray(positions, np.float64).reshape(-1, 2)
    w = np.concatenate([np.asarray(params.walls, np.float64).reshape(-1, 4), _BORDER])  # [W, 4]
    a, ab = w[:, :2], w[:, 2:] - w[:, :2]  # [W, 2]
    t = np.einsum("mwk,wk->mw", p[:, None, :] - a[None], ab) / np.sum(ab * ab, axis=1)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]  # [m, W, 2]
    return np.min(np.linalg.norm(p[:, None, :] - foot, axis=-1), axis=1).astype(np.float32)
