"""Family 2 of ``rljc scaling-actions --family maze``: the paper's maze with more to
control.

The action has ``a`` components: ``a = 1`` is the paper's heading; ``a = 2`` adds the step
length (``(heading, length)``, the move ``step * length`` with ``length`` in ``[0, 1]``); for
``a > 2`` the last ``a - 2`` components change nothing (``envs.maze.dynamics``). ``n`` random
interactions (``collect_random_actions``: the same starts, headings and noise as ``rljc
train``'s data at ``a = 1``) are seen through the paper's visual sensor (or the true position,
``percepts = "position"``, where the neural and Extra-Trees baselines also run), fitted, and
scored in closed loop by the maze's ``evaluate`` (1,000 fixed starts, horizon 100): the scale is
the paper maze's, 0 for uniform headings at full length and 1 for the fine reference at full
length, so the scores of every ``a`` compare. The row's ``ignored_fraction`` is the fraction of
the trees' action tests that land on the ignored components (the target: under 5 %).

RLVC gets its own ``n`` interactions (``rlvc_data``, from the key of ``rljc train``'s RLVC
data) whose actions are uniform rows of a discrete table (``rlvc_actions``): the 4 headings of
``rljc train``'s RLVC, 2 step lengths (0.5, 1) and 2 levels (0.25, 0.75) of each ignored
component, so its table has ``4 * 2^(a - 1)`` actions per class for ``a >= 2`` (``actions``
in its row); it has no action tests.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import time

import jax
import jax.numpy as jnp
import numpy as np

import rljc_jax as rj
from rljc_jax.envs.maze import (
    action_bounds,
    collect_discrete_actions,
    collect_random_actions,
    get_maze,
)
from rljc_jax.envs.maze.evaluate import evaluate
from rljc_jax.envs.maze.ground_truth import GRID_HEADINGS
from rljc_jax.experiments import learners as L
from rljc_jax.experiments import train as T
from rljc_jax.experiments.config import TrainConfig
from rljc_jax.experiments.scaling_cube import action_tests, greedy_cost_us, kept_columns

__all__ = ["LEARNERS", "DEFAULTS", "maze_data", "rlvc_actions", "rlvc_data", "run_learner",
           "ignored_sensitivity"]  # fmt: skip

LEARNERS = L.names("scaling-actions")
"""The learners of the family (``rljc_jax.experiments.learners``; those with
``real_percepts``, the neural and Extra-Trees baselines, need ``percepts = "position"``)."""

RLVC_LENGTHS = (0.5, 1.0)  # the step length's levels (a >= 2)
RLVC_IGNORED = (0.25, 0.75)  # each ignored component's levels (a >= 3)

DEFAULTS = {"percepts": "visual", "forest_trees": 10, "forest_iterations": 40,
            "neural_iterations": 30, "nfq_samples": 64, "et_trees": 50, "et_iterations": 50,
            "n_eval_starts": 1000, "horizon": 100, "action_alpha": 0.0}  # fmt: skip

_BASE = TrainConfig()  # the paper's engine settings, sensor and evaluation


@functools.cache
def _sensor():
    return T.build_sensor(_BASE)[2]


def maze_data(a: int, n: int, seed: int, percepts: str) -> rj.Transitions:
    """The ``n`` random interactions of a run, seen through ``percepts``."""
    rt = collect_random_actions(T.data_keys(seed)[0], get_maze(_BASE.maze), n, a)
    if percepts == "visual":
        return T.sensed_transitions(_sensor(), *rt)
    return T.real_transitions(*rt)


def rlvc_actions(a: int) -> np.ndarray:
    """``float32[m, a]``: RLVC's discrete actions, every combination of the 4 headings of
    ``rljc train``'s RLVC, 2 step lengths (``a >= 2``) and 2 levels of each ignored component:
    ``m = 4 * 2^(a - 1)`` for ``a >= 2`` (4, 8, 16, 32, 128, 512 at a = 1, 2, 3, 4, 6, 8)."""
    levels = [GRID_HEADINGS] + [RLVC_LENGTHS] * (a >= 2) + [RLVC_IGNORED] * max(a - 2, 0)
    return np.array(list(itertools.product(*levels)), np.float32).reshape(-1, a)


def rlvc_data(a: int, n: int, seed: int, percepts: str) -> rj.Transitions:
    """``n`` interactions with uniform actions of :func:`rlvc_actions` (their row ids), from
    the RLVC key of ``rljc train`` (at ``a = 1`` its RLVC data, ``collect_discrete``)."""
    moves = collect_discrete_actions(T.data_keys(seed)[1], get_maze(_BASE.maze), n,
                                     rlvc_actions(a))  # fmt: skip
    if percepts == "visual":
        return T.sensed_transitions(_sensor(), *moves)
    return T.real_transitions(*moves)


def _task(a: int, seed: int, settings: dict) -> L.Task:
    low, high = action_bounds(a)
    return L.Task(_BASE.rljc_config().replace(seed=seed), low, high, settings,
                  et_actions=(36 * min(a, 2), 72 * min(a, 2)))  # fmt: skip


def ignored_sensitivity(model, data: rj.Transitions, a: int, seed: int, m: int = 2000):
    """How much the learned Q follows the ignored components, against the heading: the mean
    ``|Q(s, a') - Q(s, a)|`` over ``m`` of the database's pairs when ``a'`` redraws the ignored
    components (uniform in [0, 1]), divided by the same when ``a'`` redraws the heading (None
    for ``a < 3``). The dynamics ignore those components, so the true ratio is 0; a test on
    one that splits noise at the bottom of a tree moves Q little."""
    if a < 3:
        return None
    low, high = action_bounds(a)
    rng = np.random.default_rng(seed)
    idx = rng.choice(data.n, size=min(m, data.n), replace=False)
    obs, action = data.obs.take(idx), np.asarray(data.action)[idx]
    q0 = np.asarray(model.q(obs, action))
    ignored, heading = action.copy(), action.copy()
    ignored[:, 2:] = rng.uniform(0.0, 1.0, (len(idx), a - 2))
    heading[:, 0] = rng.uniform(low[0], high[0], len(idx))
    moved = np.mean(np.abs(np.asarray(model.q(obs, heading)) - q0))
    return float(np.mean(np.abs(np.asarray(model.q(obs, ignored)) - q0)) / max(moved, 1e-12))


def run_learner(learner: str, a: int, n: int, seed: int, settings: dict) -> dict:
    """Fit and score one learner on the maze with ``a`` action components; a results row."""
    if settings["percepts"] not in ("visual", "position"):
        raise ValueError(f"percepts must be 'visual' or 'position', got {settings['percepts']!r}")
    entry = L.get(learner, LEARNERS)
    if entry.real_percepts and settings["percepts"] != "position":
        raise ValueError(f"{learner} takes real percepts: use percepts 'position'")
    to_action = lambda action: action  # noqa: E731
    table = rlvc_actions(a) if entry.discrete_actions else None  # its own discrete actions
    if table is not None:
        data = rlvc_data(a, n, seed, settings["percepts"])
        t0 = time.perf_counter()
        model = entry.fit(data, dataclasses.replace(_task(a, seed, settings), n_actions=len(table)))
        to_action = lambda ids: jnp.asarray(table)[ids]  # noqa: E731
    else:
        data = maze_data(a, n, seed, settings["percepts"])
        t0 = time.perf_counter()
        model = entry.fit(data, _task(a, seed, settings))
    seconds = time.perf_counter() - t0
    pf = model.policy_fn()
    if settings["percepts"] == "visual":  # the sensor, then the policy, in one jit
        policy = T.closed_loop(pf, _sensor(), to_action)
    else:
        policy = jax.jit(lambda pos: to_action(pf(None, pos)))
    ev = evaluate(policy, get_maze(_BASE.maze), n_starts=settings["n_eval_starts"],
                  horizon=settings["horizon"], seed=seed, gamma=_BASE.gamma,
                  reference=_BASE.reference)  # fmt: skip
    per = action_tests(None if entry.joint_trees is None else entry.joint_trees(model), a)
    total = sum(per) if per is not None else 0
    return {
        "learner": learner, "d": a, "n": n, "seed": seed,
        "normalized_score": ev.score, "success_rate": ev.success_rate,
        "size": int(model.n_leaves), "bytes": int(model.nbytes),
        "action_tests_per_component": per,
        "action_columns": kept_columns(model),
        "ignored_fraction": (float(sum(per[2:]) / total) if per is not None and total else None),
        "ignored_sensitivity": (None if table is not None
                                else ignored_sensitivity(model, data, a, seed)),  # fmt: skip
        "actions": None if table is None else len(table),
        "fit_seconds": round(seconds, 2),
        "greedy_us": round(greedy_cost_us(policy, 2, low=0.0, high=1.0), 2),
    }  # fmt: skip
