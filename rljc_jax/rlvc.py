"""RLVC (paper section 2): a percept-only classifier with a Q table per discrete action.

Shares the tree, the leaf assignment, the outer loop (``learner.run``) and the split search with
RLJC: the split search runs on segments ``(perceptual class, action)`` (Eqs. 9-10) and the
chosen feature splits the class for all actions (the best accepted segment of each class wins).
Q-table cells with no interaction are left out of the max of Eq. (8).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import _prep
from ._jit import quick_jit
from .fixed_point import iterate
from .learner import (
    Assignment,
    Decision,
    Evaluation,
    Scalars,
    initial_capacity,
    read_choice,
    run,
    search_segments,
    select_best,
    stacked_columns,
)
from .models import RLVCModel
from .tree import BIT, REAL, JointTree
from .types import RLJCConfig, Transitions

__all__ = ["fit_rlvc", "rlvc_fqi", "RLVCLearner"]


def _state_values(r, count):
    """max over the actions with data of r[l, a] (Eq. 8); 0 for a class with no data."""
    v = jnp.max(jnp.where(count > 0, r, -jnp.inf), axis=1)
    return jnp.where(jnp.isfinite(v), v, 0.0)


@partial(jax.jit, static_argnames=("n_actions", "n_leaves_cap"))
def rlvc_fqi(
    leaf,
    action,
    next_leaf,
    reward,
    done,
    r0,
    gamma,
    tol,
    max_iter,
    *,
    n_actions: int,
    n_leaves_cap: int,
):
    """Value iteration on the table ``r: float32[Lc, m]`` (Eqs. 4, 16); returns
    ``(r, sweeps, delta, residuals float32[n])``."""
    cell = leaf * n_actions + action
    size = n_leaves_cap * n_actions
    count = jax.ops.segment_sum(jnp.ones_like(reward), cell, size).reshape(n_leaves_cap, -1)
    mean_r = jax.ops.segment_sum(reward, cell, size).reshape(n_leaves_cap, -1) / jnp.maximum(
        count, 1.0
    )
    live = jnp.where(done, 0.0, 1.0)

    def sweep(r):
        v = _state_values(r, count)
        boot = jax.ops.segment_sum(live * v[next_leaf], cell, size).reshape(n_leaves_cap, -1)
        return jnp.where(count > 0, mean_r + gamma * boot / jnp.maximum(count, 1.0), r)

    r, i, delta = iterate(sweep, r0, tol, max_iter)
    res = r[leaf, action] - reward - gamma * live * _state_values(r, count)[next_leaf]
    return r, i, delta, res, count


@quick_jit(static_argnames=("n_actions", "n_leaves_cap"))
def _evaluate(leaf, action, rows, reward, done, r0, gamma, tol, max_iter, *, n_actions: int,
              n_leaves_cap: int):  # fmt: skip
    """``rlvc_fqi`` with its scalars as one ``float32[2]`` (sweeps, last change); ``rows`` the
    next percepts' one compatible leaf, ``int32[n, 1]``."""
    r, sweeps, delta, res, count = rlvc_fqi(
        leaf, action, rows[:, 0], reward, done, r0, gamma, tol, max_iter,
        n_actions=n_actions, n_leaves_cap=n_leaves_cap,
    )  # fmt: skip
    scalars = jnp.stack([sweeps.astype(jnp.float32), delta])
    return r, res, count, scalars


class RLVCLearner:
    """The perceptual learner: a percept-only tree, a Q table ``float32[Lc, m]``."""

    def __init__(self, prep, config: RLJCConfig, tree: JointTree, action, n_actions: int):
        self.prep, self.config, self.tree = prep, config, tree
        self.action, self.n_actions = action, n_actions
        self.scalars = Scalars.of(config, prep.reward_scale)
        self.columns = stacked_columns(prep.real, None, True, False)
        self.assignment = Assignment.compute(
            prep, tree, None, 1, self.columns, m=n_actions, cell_action=action
        )

    def step(self, values):
        """FQI and the residuals, then the split search, read in one transfer."""
        # a percept-only tree has one compatible leaf per percept: its rows never overflow
        prep, c, a = self.prep, self.scalars, self.assignment
        r, res, count, scalars = _evaluate(
            a.leaf, self.action, a.rows, prep.reward, prep.done, values, c.gamma, c.fqi_tol,
            c.fqi_max_iter, n_actions=self.n_actions, n_leaves_cap=self.tree.leaf_capacity,
        )  # fmt: skip
        segments = self.tree.leaf_capacity * self.n_actions
        packed = search_segments(
            prep, self.config, c, res, a.segment, segments, None, a.orders, scalars,
            percept_splits=True, action_splits=False,
        )  # fmt: skip
        host, extra = read_choice(packed, segments)
        sweeps, delta = extra.tolist()
        evaluation = Evaluation(
            values=r,
            residual=res,
            segment=a.segment,
            num_segments=segments,
            fqi_iterations=int(sweeps),
            fqi_delta=float(delta),
            n_groups=self.tree.n_leaves,
            extra={"count": count},
        )
        return evaluation, host

    def decide(self, choice: dict, room: int):
        """Per class: the accepted (class, action) segment with the largest score."""
        n, m = self.tree.n_leaves, self.n_actions
        accept = choice["accept"][: n * m].reshape(n, m)
        score = np.where(accept, choice["score"][: n * m].reshape(n, m), -np.inf)
        best_a = np.argmax(score, axis=1)
        best_s = score[np.arange(n), best_a]
        leaves = select_best(best_s, np.isfinite(best_s), room)
        decisions = []
        for leaf in leaves:
            s = int(leaf) * m + int(best_a[leaf])
            kind = int(choice["kind"][s])
            assert kind in (BIT, REAL)
            decisions.append(
                Decision(int(leaf), kind, int(choice["index"][s]), float(choice["threshold"][s]))
            )
        aliased = choice["aliased"][: n * m].reshape(n, m)
        return decisions, int(aliased.any(axis=1).sum())

    def refine(self, values, split_node, new_leaf):
        self.assignment, values = self.assignment.refine(
            self.prep, self.tree, None, self.columns, split_node, new_leaf, values
        )
        return values

    def snapshot(self, values, history, complete, evaluation) -> RLVCModel:
        prep = self.prep
        return RLVCModel(
            tree=self.tree.copy(),
            values=values.copy(),
            counts=np.array(evaluation.extra["count"]),
            n_actions=self.n_actions,
            config=self.config,
            vocab_size=prep.vocab_size,
            real_dim=prep.real_dim,
            has_bits=prep.bits is not None,
            history=history,
            complete=complete,
        )


def fit_rlvc(
    data: Transitions,
    n_actions: int,
    config: RLJCConfig | None = None,
    *,
    callback: Callable[[RLVCModel], None] | None = None,
    verbose: bool = False,
    capacity: int | None = None,
) -> RLVCModel:
    """RLVC on integer actions ``int32[n]`` in ``[0, n_actions)``.

    ``callback``, ``verbose`` and ``capacity`` are those of :func:`rljc_jax.fit`.
    """
    config = RLJCConfig() if config is None else config
    if not isinstance(config, RLJCConfig):
        raise TypeError(f"config must be an RLJCConfig, got {type(config).__name__}")
    if isinstance(n_actions, bool) or not isinstance(n_actions, (int, np.integer)):
        raise TypeError("n_actions must be an int")
    if n_actions < 1:
        raise ValueError(f"n_actions must be >= 1, got {n_actions}")
    prep, host = _prep.prepare(data, discrete=True)
    if host.action.min() < 0 or host.action.max() >= n_actions:
        raise ValueError(
            f"action ids must lie in [0, {n_actions}), found "
            f"[{host.action.min()}, {host.action.max()}]"
        )
    n_actions = int(n_actions)
    no_action = np.zeros((0,), np.float32)
    tree = JointTree.root(
        no_action, no_action, capacity=capacity or initial_capacity(prep.n, config)
    )
    values = np.zeros((tree.leaf_capacity, n_actions), np.float32)
    values[0] = float(np.mean(host.reward))
    learner = RLVCLearner(prep, config, tree, jax.device_put(host.action), n_actions)
    return run(learner, values, [], config, callback=callback, verbose=verbose)
