"""The hypercube task family: every action component matters.

A point ``x`` in the unit hypercube ``[0, 1]^d`` is both the state and the percept (``d`` real
components). An action ``a`` in ``[-1, 1]^d`` (clipped) moves it by ``step * a`` plus Gaussian
noise of sd ``noise`` per component, clipped to the cube. The goal is the centred cube
``|x_i - 0.5| < w`` for every ``i``: entering it earns ``REWARD`` and ends the episode; every
other move earns 0. ``w = goal_volume ** (1 / d) / 2``, so the goal holds the same fraction of
the cube (and random data reaches it about as often) whatever ``d``. Discount 0.9.

Each component has to be steered towards the middle independently, so a policy that ignores
one fails. Without noise the optimal value is closed form: the moves needed are
``k(x) = ceil(max_i (|x_i - 0.5| - w)_+ / step)`` (an L-infinity distance: all components move
at once), and ``V*(x) = gamma ** (k(x) - 1) * REWARD`` outside the goal. The reference policy
``a_i = clip((0.5 - x_i) / step, -1, 1)`` attains it.

Functional and vectorized like the maze: ``step`` / ``step_batch``, ``collect_random`` (one
jit), ``rollout`` (``lax.scan``) and ``evaluate`` (normalized score between the uniform random
policy, 0, and the reference, 1, on fixed starts).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "GAMMA",
    "REWARD",
    "CubeParams",
    "make_cube",
    "in_goal",
    "step",
    "step_batch",
    "sample_outside",
    "collect_random",
    "optimal_value",
    "reference_policy",
    "random_policy",
    "rollout",
    "evaluate",
    "CubeEval",
]

GAMMA = 0.9
REWARD = 1.0


@dataclass(frozen=True, eq=False)
class CubeParams:
    """The task of dimension ``d`` (static: it is the percept's and the action's size)."""

    d: int
    step: jax.Array  # float32[]
    noise: jax.Array  # float32[]
    half_width: jax.Array  # float32[] the goal cube's half side w


jax.tree_util.register_dataclass(
    CubeParams, data_fields=["step", "noise", "half_width"], meta_fields=["d"]
)


def make_cube(d: int, step: float = 0.1, noise: float = 0.01, goal_volume: float = 0.05):
    """The task of dimension ``d`` (validated)."""
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1:
        raise ValueError(f"make_cube: d must be an int >= 1, got {d!r}")
    if not (0 < step <= 1) or not (noise >= 0) or not (0 < goal_volume < 1):
        raise ValueError("make_cube: need 0 < step <= 1, noise >= 0 and 0 < goal_volume < 1, "
                         f"got {step}, {noise}, {goal_volume}")  # fmt: skip
    w = 0.5 * goal_volume ** (1.0 / d)
    return CubeParams(int(d), jnp.float32(step), jnp.float32(noise), jnp.float32(w))


def in_goal(x, params: CubeParams):
    """``bool[...]``: ``x float32[..., d]`` lies in the goal cube."""
    return jnp.all(jnp.abs(x - 0.5) < params.half_width, axis=-1)


def step(key, x, action, params: CubeParams):
    """One move: ``(next float32[d], reward float32[], done bool[])``."""
    a = jnp.clip(jnp.asarray(action, jnp.float32).reshape(params.d), -1.0, 1.0)
    noise = params.noise * jax.random.normal(key, (params.d,), jnp.float32)
    nxt = jnp.clip(x + params.step * a + noise, 0.0, 1.0)
    done = in_goal(nxt, params)
    return nxt, jnp.where(done, jnp.float32(REWARD), 0.0), done


step_batch = jax.vmap(step, in_axes=(0, 0, 0, None))
"""``step`` over keys ``[m]``, points ``float32[m, d]``, actions ``float32[m, d]``."""


def sample_outside(key, params: CubeParams, n: int):
    """``float32[n, d]`` uniform points of the cube outside the goal (rejection, one loop)."""

    def cond(carry):
        return ~jnp.all(carry[2])

    def body(carry):
        key, x, ok = carry
        key, sub = jax.random.split(key)
        cand = jax.random.uniform(sub, (n, params.d), jnp.float32)
        x = jnp.where(ok[:, None], x, cand)
        return key, x, ~in_goal(x, params)

    init = (key, jnp.zeros((n, params.d), jnp.float32), jnp.zeros((n,), bool))
    return jax.lax.while_loop(cond, body, init)[1]


class CubeTransitions(NamedTuple):
    pos: jax.Array  # float32[n, d]
    action: jax.Array  # float32[n, d], uniform in [-1, 1]
    reward: jax.Array  # float32[n]
    next_pos: jax.Array  # float32[n, d]
    done: jax.Array  # bool[n]


@functools.partial(jax.jit, static_argnames=("n",))
def collect_random(key, params: CubeParams, n: int) -> CubeTransitions:
    """``n`` independent transitions from uniform starts outside the goal, uniform actions."""
    k_pos, k_act, k_step = jax.random.split(key, 3)
    x = sample_outside(k_pos, params, n)
    a = jax.random.uniform(k_act, (n, params.d), jnp.float32, -1.0, 1.0)
    nxt, reward, done = step_batch(jax.random.split(k_step, n), x, a, params)
    return CubeTransitions(x, a, reward, nxt, done)


def optimal_value(x, params: CubeParams, gamma: float = GAMMA):
    """``float32[...]`` V* of the noiseless task at ``x float32[..., d]`` (0 in the goal)."""
    gap = jnp.max(jnp.maximum(jnp.abs(x - 0.5) - params.half_width, 0.0), axis=-1)
    k = jnp.maximum(jnp.ceil(gap / params.step), 1.0)
    return jnp.where(in_goal(x, params), 0.0, REWARD * jnp.float32(gamma) ** (k - 1.0))


def reference_policy(x, params: CubeParams):
    """``float32[m, d]``: every component straight to the middle (optimal without noise)."""
    return jnp.clip((0.5 - x) / params.step, -1.0, 1.0)


def random_policy(x, key):
    return jax.random.uniform(key, x.shape, jnp.float32, -1.0, 1.0)


class CubeRollout(NamedTuple):
    discounted_return: jax.Array  # float32[m]
    success: jax.Array  # bool[m]
    steps: jax.Array  # int32[m], -1 if not reached


@functools.partial(jax.jit, static_argnames=("policy", "horizon", "gamma", "takes_key"))
def rollout(key, params: CubeParams, policy: Callable, starts, horizon: int,
            gamma: float = GAMMA, takes_key: bool = False) -> CubeRollout:  # fmt: skip
    """``m`` closed-loop episodes of at most ``horizon`` moves (finished ones are frozen)."""
    m = starts.shape[0]

    def body(carry, t):
        key, x, done, ret, steps = carry
        key, k_pol, k_step = jax.random.split(key, 3)
        a = policy(x, k_pol) if takes_key else policy(x)
        nxt, r, d = step_batch(jax.random.split(k_step, m), x, a, params)
        live = ~done
        ret = ret + jnp.where(live, r * jnp.float32(gamma) ** t, 0.0)
        steps = jnp.where(live & d, t + 1, steps)
        x = jnp.where(live[:, None], nxt, x)
        return (key, x, done | d, ret, steps), None

    init = (key, starts, jnp.zeros((m,), bool), jnp.zeros((m,), jnp.float32),
            jnp.full((m,), -1, jnp.int32))  # fmt: skip
    (_, _, done, ret, steps), _ = jax.lax.scan(body, init, jnp.arange(horizon))
    return CubeRollout(ret, done, steps)


_REFERENCES: dict = {}


def _reference_of(params: CubeParams):
    """The reference policy of ``params`` as one function object per task (a static argument
    of ``rollout``: the same object reuses the compilation)."""
    key = (params.d, float(params.step), float(params.noise), float(params.half_width))
    if key not in _REFERENCES:
        _REFERENCES[key] = functools.partial(reference_policy, params=params)
    return _REFERENCES[key]


class CubeEval(NamedTuple):
    score: float  # (J - J_random) / (J_reference - J_random)
    success_rate: float
    J: float
    J_random: float
    J_reference: float


_EVAL_STREAM = 0x63756265  # "cube"


def evaluate(policy: Callable, params: CubeParams, n_starts: int = 1000, horizon: int = 50,
             seed: int = 0, gamma: float = GAMMA) -> CubeEval:  # fmt: skip
    """The closed-loop score of a jittable ``policy: float32[m, d] -> float32[m, d]``."""
    k_starts, k_roll = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed),
                                                           _EVAL_STREAM))  # fmt: skip
    starts = sample_outside(k_starts, params, n_starts)
    mine = rollout(k_roll, params, policy, starts, horizon, gamma)
    rnd = rollout(k_roll, params, random_policy, starts, horizon, gamma, takes_key=True)
    ref = rollout(k_roll, params, _reference_of(params), starts, horizon, gamma)
    j, j_r, j_s = (float(np.mean(np.asarray(r.discounted_return))) for r in (mine, rnd, ref))
    span = j_s - j_r
    return CubeEval(
        score=(j - j_r) / span if span > 0 else math.nan,
        success_rate=float(np.mean(np.asarray(mine.success))),
        J=j,
        J_random=j_r,
        J_reference=j_s,
    )
