"""Family 1 of ``rljc scaling-actions --family cube``: how RLJC scales with the
dimensionality of the action on a task where every component matters
(``rljc_jax.envs.hypercube``), against neural fitted Q, a batch actor-critic and
FQI + Extra-Trees on the same data.

For each dimension ``d`` and data seed, ``n`` random interactions (uniform starts outside the
goal, uniform actions in ``[-1, 1]^d``) are collected once; every learner fits them and is
scored in closed loop (``hypercube.evaluate``: 0 = the uniform random policy, 1 = the
reference). RLVC gets its own ``n`` interactions whose actions are drawn from the ``2^d``
corners ``{-1, 1}^d`` (its Q table has ``2^d`` columns). Recorded per run: normalized score,
success, the model's size (joint classes, or parameters for the networks), action tests per
component (the joint trees), the components a screened forest could test (``action_columns``
of ``rljc-forest-screened``: ``rj.screen_actions``), fit seconds, the cost of one greedy
action (microseconds, the compiled policy on 1,000 percepts), and bytes; for NFQ also
``samples_needed``, the number of uniform action samples its max needs to come within 1 % of
the best mean max found over 1,000 states (``baselines.samples_needed``, 4 to 4,096 samples).
``rljc_jax.experiments.scaling_actions`` runs the grid.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import rljc_jax as rj
from rljc_jax.envs import hypercube as hc
from rljc_jax.experiments import learners as L
from rljc_jax.experiments.train import real_transitions
from rljc_jax.tree import ACTION

__all__ = [
    "LEARNERS",
    "DEFAULTS",
    "cube_data",
    "run_learner",
    "action_tests",
    "kept_columns",
    "greedy_cost_us",
]


LEARNERS = L.names("scaling-actions")
"""The learners of the family (``rljc_jax.experiments.learners``), in the order of its tables."""


def cube_data(params: hc.CubeParams, n: int, seed: int) -> rj.Transitions:
    """The ``n`` random interactions of a run."""
    return real_transitions(*hc.collect_random(jax.random.PRNGKey(seed), params, n))


def _corners(d: int) -> np.ndarray:
    """``float32[2^d, d]``: the actions ``{-1, 1}^d`` of RLVC."""
    bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1
    return (2.0 * bits - 1.0).astype(np.float32)


def _rlvc_data(params, n: int, seed: int):
    """``n`` interactions from the same starts as :func:`cube_data` with uniform corner actions
    (``int32`` ids into the returned ``corners``)."""
    k_pos = jax.random.split(jax.random.PRNGKey(seed), 3)[0]  # collect_random's starts
    pos = hc.sample_outside(k_pos, params, n)
    corners = _corners(params.d)
    idx = jax.random.randint(jax.random.PRNGKey(seed + 7919), (n,), 0, 2**params.d)
    nxt, reward, done = hc.step_batch(jax.random.split(jax.random.PRNGKey(seed + 104729), n),
                                      pos, jnp.asarray(corners)[idx], params)  # fmt: skip
    return real_transitions(pos, idx, reward, nxt, done), corners


def action_tests(trees: list | None, d: int) -> list[int] | None:
    """Action tests per component of joint ``trees`` (a learner's ``joint_trees`` of its model;
    None for a model of no joint trees)."""
    if trees is None:
        return None
    out = [0] * d
    for t in trees:
        kind, index = t.kind[: t.n_nodes], t.index[: t.n_nodes]
        for i in range(d):
            out[i] += int(np.sum((kind == ACTION) & (index == i)))
    return out


def kept_columns(model) -> list[int] | None:
    """The action components a screened forest could test (None: all of them)."""
    columns = getattr(model, "action_columns", None)
    return None if columns is None else list(columns)


def greedy_cost_us(policy, d: int, low: float = 0.0, high: float = 1.0) -> float:
    """Microseconds per greedy action of the compiled ``policy`` on 1,000 uniform percepts of
    ``d`` components in ``[low, high]`` (the second of two calls: no compilation)."""
    x = jax.random.uniform(jax.random.PRNGKey(0), (1000, d), minval=low, maxval=high)
    jax.block_until_ready(policy(x))
    t = time.perf_counter()
    jax.block_until_ready(policy(x))
    return (time.perf_counter() - t) / 1000 * 1e6


def run_learner(learner: str, d: int, n: int, seed: int, settings: dict) -> dict:
    """Fit and score one learner on one task; a ``results.json`` row."""
    params = hc.make_cube(d, step=settings["step"], noise=settings["noise"])
    low, high = [-1.0] * d, [1.0] * d
    entry = L.get(learner, LEARNERS)
    task = L.Task(rj.RLJCConfig(gamma=hc.GAMMA, seed=seed), low, high, settings,
                  et_actions=(64, 256))  # fmt: skip
    t0 = time.perf_counter()
    if entry.discrete_actions:  # RLVC: its own data, actions are ids of the 2^d corners
        data, corners = _rlvc_data(params, n, seed)
        model = entry.fit(data, dataclasses.replace(task, n_actions=corners.shape[0]))
        pf, table = model.policy_fn(), jnp.asarray(corners)

        def policy(x):
            return table[pf(None, x)]
    else:
        data = cube_data(params, n, seed)
        model = entry.fit(data, task)
        pf = model.policy_fn()

        def policy(x):
            return pf(None, x)

    seconds = time.perf_counter() - t0
    policy = jax.jit(policy)
    ev = hc.evaluate(policy, params, n_starts=settings["n_eval_starts"],
                     horizon=settings["horizon"], seed=seed)  # fmt: skip
    per = action_tests(None if entry.joint_trees is None else entry.joint_trees(model), d)
    extra = {}
    if entry.probe is not None:  # NFQ: how many sampled actions the max needs at this d
        states = hc.sample_outside(jax.random.PRNGKey(seed + 31), params, 1000)
        extra = entry.probe(model, states, seed)
    return {**extra,
        "learner": learner, "d": d, "n": n, "seed": seed,
        "normalized_score": ev.score, "success_rate": ev.success_rate,
        "size": int(model.n_leaves), "bytes": int(model.nbytes),
        "action_tests_per_component": per,
        "action_columns": kept_columns(model),
        "fit_seconds": round(seconds, 2),
        "greedy_us": round(greedy_cost_us(policy, d), 2),
    }  # fmt: skip


DEFAULTS = {"step": 0.1, "noise": 0.01, "forest_trees": 10, "forest_iterations": 30,
            "neural_iterations": 30, "nfq_samples": 64, "et_trees": 50, "et_iterations": 30,
            "n_eval_starts": 1000, "horizon": 50, "action_alpha": 0.0}  # fmt: skip
"""``action_alpha``: ``RLJCConfig.action_alpha`` of the RLJC learners (0: none, one gate)."""
