"""RLVC (paper section 2): a percept-only classifier with a Q table per discrete action.

Shares the tree, the leaf assignment and the split kernel with RLJC: the split kernel runs on
segments ``(perceptual class, action)`` (Eqs. 9-10) and the chosen feature splits the class for
all actions (the best accepted segment of each class wins). Q-table cells with no interaction
are left out of the max of Eq. (8).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import _prep
from .rljc import (
    IterationStats,
    TreeModel,
    _initial_capacity,
    _progress_line,
    _read,
    apply_splits,
    split_aliased_segments,
)
from .tree import BIT, REAL, JointTree, assign_leaves, refine_leaves
from .types import RLJCConfig, Transitions

__all__ = ["fit_rlvc", "RLVCModel", "load_rlvc"]

FORMAT = "rljc_jax.RLVCModel"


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

    def body(state):
        r, i, _ = state
        new = sweep(r)
        return new, i + 1, jnp.max(jnp.abs(new - r))

    def cond(state):
        return (state[1] < max_iter) & (state[2] >= tol)

    r, i, delta = jax.lax.while_loop(cond, body, (r0, jnp.int32(0), jnp.float32(jnp.inf)))
    res = r[leaf, action] - reward - gamma * live * _state_values(r, count)[next_leaf]
    return r, i, delta, res, count


def fit_rlvc(
    data: Transitions,
    n_actions: int,
    config: RLJCConfig | None = None,
    *,
    callback=None,
    verbose: bool = False,
) -> RLVCModel:
    """RLVC on integer actions ``int32[n]`` in ``[0, n_actions)``."""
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
    tree = JointTree.root(no_action, no_action, capacity=_initial_capacity(prep.n, config))
    r = np.zeros((tree.leaf_capacity, n_actions), np.float32)
    r[0] = float(np.mean(host.reward))
    history = []
    action = jnp.asarray(host.action)
    assignment = _Leaves.compute(prep, tree)
    while True:
        k = len(history)
        t0 = time.perf_counter()
        times = {}
        leaf, next_leaf = assignment.leaf, assignment.next_leaf
        tol = jnp.float32(config.fqi_tol * prep.reward_scale)
        r_dev, sweeps, delta, res, count = rlvc_fqi(
            leaf,
            action,
            next_leaf,
            prep.reward,
            prep.done,
            jnp.asarray(r),
            jnp.float32(config.gamma),
            tol,
            config.fqi_max_iter,
            n_actions=n_actions,
            n_leaves_cap=tree.leaf_capacity,
        )
        sweeps, delta = int(sweeps), float(delta)
        t_split = time.perf_counter()
        times["fqi"] = t_split - t0
        # segments (class, action); only the aliased ones are searched (packed buckets)
        choice = split_aliased_segments(
            prep,
            config,
            res,
            _cells(leaf, action, n_actions),
            tree.leaf_capacity * n_actions,
            None,
            percept_splits=True,
            action_splits=False,
        )
        r = np.array(r_dev)
        times["split"] = time.perf_counter() - t_split
        n_leaves = tree.n_leaves
        decisions = []
        if k < config.max_iterations:
            decisions = _decide(choice, n_leaves, n_actions, config.max_leaves - n_leaves)
        seg_count = choice.count[: n_leaves * n_actions]
        seg_var = choice.variance[: n_leaves * n_actions]
        aliased = choice.aliased[: n_leaves * n_actions].reshape(n_leaves, -1)
        r, assignment = apply_splits(prep, tree, r, decisions, assignment, times)
        stats = IterationStats(
            iteration=k,
            n_leaves=n_leaves,
            n_aliased=int(aliased.any(axis=1).sum()),
            splits_percept=len(decisions),
            splits_action=0,
            fqi_iterations=sweeps,
            fqi_delta=delta,
            residual_variance=float((seg_count * seg_var).sum() / max(seg_count.sum(), 1.0)),
            n_groups=n_leaves,
            seconds=time.perf_counter() - t0,
            stage_seconds=times,
        )
        history.append(stats)
        if verbose:
            print(_progress_line(stats), flush=True)
        model = RLVCModel(
            tree=tree.copy(),
            values=r.copy(),
            counts=np.array(count),
            n_actions=n_actions,
            config=config,
            vocab_size=prep.vocab_size,
            real_dim=prep.real_dim,
            has_bits=prep.bits is not None,
            history=list(history),
            complete=not decisions,
        )
        if callback is not None:
            callback(model)
        if not decisions:
            return model


@partial(jax.jit, static_argnames=("n_actions",))
def _cells(leaf, action, n_actions: int):
    """Segment ``(class, action)`` of every interaction (Eq. 9)."""
    return leaf * n_actions + action


@dataclass
class _Leaves:
    """The perceptual class of every ``s_t`` and ``s_{t+1}``, kept on the device and refined
    after each iteration's splits in place of being recomputed (RLVC trees have no action
    tests: the descent ignores actions)."""

    leaf: jax.Array  # int32[n]
    next_leaf: jax.Array  # int32[n]
    leaf_capacity: int

    @classmethod
    def compute(cls, prep, tree: JointTree) -> _Leaves:
        ta = tree.as_arrays()
        leaf = assign_leaves(ta, prep.bits, prep.real, None)
        next_leaf = assign_leaves(ta, prep.next_bits, prep.next_real, None)
        return cls(leaf, next_leaf, tree.leaf_capacity)

    def refine(self, prep, tree: JointTree, split_node: np.ndarray, new_leaf: np.ndarray):
        """Apply one iteration's splits (``split_node[l]`` = node that replaced leaf ``l``)."""
        if tree.leaf_capacity != self.leaf_capacity:  # capacity doubled: recompute
            return _Leaves.compute(prep, tree)
        ta = tree.as_arrays()
        split_node, new_leaf = jnp.asarray(split_node), jnp.asarray(new_leaf)
        leaf = refine_leaves(ta, split_node, new_leaf, self.leaf, prep.bits, prep.real, None)
        next_leaf = refine_leaves(
            ta, split_node, new_leaf, self.next_leaf, prep.next_bits, prep.next_real, None
        )
        return _Leaves(leaf, next_leaf, self.leaf_capacity)


def _decide(choice, n_leaves, n_actions, room):
    """Per class: the accepted (class, action) segment with the largest score."""
    accept = np.asarray(choice.accept)[: n_leaves * n_actions].reshape(n_leaves, n_actions)
    score = np.where(
        accept,
        np.asarray(choice.score)[: n_leaves * n_actions].reshape(n_leaves, n_actions),
        -np.inf,
    )
    best_a = np.argmax(score, axis=1)
    best_s = score[np.arange(n_leaves), best_a]
    leaves = np.flatnonzero(np.isfinite(best_s))
    if len(leaves) > room:
        keep = np.lexsort((leaves, -best_s[leaves]))[:room]
        leaves = np.sort(leaves[keep])
    kind, index = np.asarray(choice.kind), np.asarray(choice.index)
    threshold = np.asarray(choice.threshold)
    out = []
    for leaf in leaves:
        s = int(leaf) * n_actions + int(best_a[leaf])
        assert kind[s] in (BIT, REAL)
        out.append((int(leaf), int(kind[s]), int(index[s]), float(threshold[s])))
    return out


@dataclass
class RLVCModel(TreeModel):
    """A perceptual classifier C_k with its Q table ``r[class, action]`` (Eq. 4)."""

    tree: JointTree
    values: np.ndarray  # float32[leaf capacity, n_actions]
    counts: np.ndarray  # float32[leaf capacity, n_actions], interactions per cell
    n_actions: int
    config: RLJCConfig
    vocab_size: int
    real_dim: int
    has_bits: bool
    history: list = field(default_factory=list)
    complete: bool = True

    @property
    def n_values(self) -> int:
        """Size of the Q table, classes x actions (the paper's 205 x 4 = 820)."""
        return self.n_leaves * self.n_actions

    def classes(self, obs) -> np.ndarray:
        bits, real, _ = _prep.query_percepts(obs, self.has_bits, self.real_dim)
        return np.asarray(assign_leaves(self.tree.as_arrays(), bits, real, None))

    def q(self, obs, action) -> np.ndarray:
        action = np.asarray(action)
        if action.dtype.kind not in "iu":
            raise TypeError(f"action must be integer action ids, got {action.dtype}")
        return self.values[self.classes(obs), action.astype(np.int64)]

    def value(self, obs) -> np.ndarray:
        return np.asarray(
            self.value_fn()(*_prep.query_percepts(obs, self.has_bits, self.real_dim)[:2])
        )

    def act(self, obs) -> np.ndarray:
        """Greedy action ids ``int32[n]`` (ties: lowest id; cells without data never win)."""
        return np.asarray(
            self.policy_fn()(*_prep.query_percepts(obs, self.has_bits, self.real_dim)[:2])
        )

    def _masked(self):
        return jnp.asarray(np.where(self.counts > 0, self.values, -np.inf).astype(np.float32))

    def value_fn(self):
        ta, q = self.tree.as_arrays(), self._masked()

        def value(bits, real):
            v = jnp.max(q[assign_leaves(ta, bits, real, None)], axis=1)
            return jnp.where(jnp.isfinite(v), v, 0.0)

        return value

    def policy_fn(self):
        """A pure, jittable ``(bits, real) -> int32[n]`` greedy policy."""
        ta, q = self.tree.as_arrays(), self._masked()

        def policy(bits, real):
            return jnp.argmax(q[assign_leaves(ta, bits, real, None)], axis=1).astype(jnp.int32)

        return policy

    def save(self, path) -> None:
        self._write(
            path,
            FORMAT,
            {"values": self.values, "counts": self.counts},
            {"n_actions": self.n_actions},
        )


def load_rlvc(path) -> RLVCModel:
    empty = np.zeros((0,), np.float32)
    arrays, meta, common = _read(path, FORMAT, full_low=empty, full_high=empty)
    return RLVCModel(
        values=arrays["values"],
        counts=arrays["counts"],
        n_actions=int(meta["n_actions"]),
        **common,
    )
