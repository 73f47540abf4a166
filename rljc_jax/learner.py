"""The outer loop J_0, J_1, ... shared by RLJC and RLVC (paper sections 2 and 3).

One iteration ``k``, whatever the learner:

1. ``evaluate``: Fitted Q Iteration on the current tree to convergence, then the Bellman
   residuals (Eqs. 8, 16, 17), on the device;
2. ``search``: the split search of the residuals' segments, one jitted call that returns a
   :class:`~rljc_jax.splits.SplitChoice` (t-test included);
3. ``decide``: the splits to make, on the host, from one transfer of the choice;
4. grow the tree by those splits (host: the tree's counters and arrays) and refine the
   per-sample :class:`Assignment` on the device;
5. ``snapshot``: the model in progress, for the callback (checkpoints) and the result.

The loop stops when an iteration makes no split (or at ``max_iterations``). A learner is a
small object with those four methods (:class:`Learner`); RLJC (``rljc.py``) and RLVC
(``rlvc.py``) are the two there are.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from .splits import SplitChoice, choose_splits, chunk_for
from .tree import (
    ACTION,
    BIT,
    REAL,
    JointTree,
    assign_leaves,
    compatible_leaves,
    refine_compatible,
    refine_leaves,
    stack_capacity,
)
from .types import IterationStats, RLJCConfig

__all__ = [
    "Assignment",
    "Decision",
    "Evaluation",
    "Learner",
    "initial_capacity",
    "progress_line",
    "run",
    "search_segments",
    "select_best",
]


class Decision(NamedTuple):
    """One split of one iteration: replace leaf ``leaf`` by the test ``(kind, index, t)``."""

    leaf: int
    kind: int
    index: int
    threshold: float


@dataclass
class Evaluation:
    """What ``evaluate`` leaves on the device for the split search, and its host scalars."""

    values: jax.Array  # float32[Lc] (RLJC) or float32[Lc, m] (RLVC)
    residual: jax.Array  # float32[n], Eq. (17)
    segment: jax.Array  # int32[n], the segment of each interaction (Eq. 18 / Eq. 9)
    num_segments: int
    fqi_iterations: int
    fqi_delta: float
    n_groups: int
    n_aliased_segments: int
    extra: dict = dataclasses.field(default_factory=dict)  # learner-specific device arrays


class Learner(Protocol):
    """What the loop needs of a learner (see the module docstring)."""

    tree: JointTree

    def evaluate(self, values: np.ndarray) -> Evaluation: ...

    def search(self, evaluation: Evaluation) -> SplitChoice: ...

    def decide(self, choice: dict, room: int) -> tuple[list[Decision], int]: ...

    def refine(self, split_node: np.ndarray, new_leaf: np.ndarray) -> None: ...

    def snapshot(self, values: np.ndarray, history: list, complete: bool, evaluation): ...


def initial_capacity(n: int, config: RLJCConfig) -> int:
    """Node capacity that holds every tree the data allows, so that growing the tree does not
    change kernel shapes (a leaf needs ``min_leaf_size`` interactions; at most ``max_leaves``).
    """
    leaves = min(config.max_leaves, max(1, n // max(1, config.min_leaf_size)))
    return max(64, 2 * (1 << (leaves - 1).bit_length()))


def _bucket(x: int, lo: int) -> int:
    return max(lo, 1 << (max(int(x), 1) - 1).bit_length())


# ------------------------------------------------------------------------ per-sample structure
@dataclass
class Assignment:
    """Per-sample structure of the current tree, on the device, refined after each iteration's
    splits in place of being recomputed: the leaf of every ``(s_t, a_t)`` and the compatible
    set (Eq. 14) of every ``s_{t+1}`` as sorted rows ``int32[n, M]`` padded with the leaf
    capacity. For a percept-only tree (RLVC) a compatible set is the one leaf of ``s_{t+1}``:
    ``M = 1``."""

    leaf: jax.Array  # int32[n]
    rows: jax.Array  # int32[n, M]
    leaf_capacity: int

    @classmethod
    def compute(cls, prep, tree: JointTree, action, width: int) -> Assignment:
        """From scratch; ``width`` is the starting row width (it doubles when too small)."""
        ta = tree.as_arrays()
        leaf = assign_leaves(ta, prep.bits, prep.real, action)
        rows = full_compatible(tree, prep.next_bits, prep.next_real, max_compat=width)
        return cls(leaf, rows, tree.leaf_capacity)

    def refine(self, prep, tree: JointTree, action, split_node, new_leaf) -> Assignment:
        """Apply one iteration's splits (``split_node[l]`` = node that replaced leaf ``l``,
        ``new_leaf[l]`` the id of its false child)."""
        if tree.leaf_capacity != self.leaf_capacity:  # capacity doubled: sentinels changed
            return Assignment.compute(prep, tree, action, self.rows.shape[1])
        ta = tree.as_arrays()
        split_node, new_leaf = jnp.asarray(split_node), jnp.asarray(new_leaf)
        leaf = refine_leaves(ta, split_node, new_leaf, self.leaf, prep.bits, prep.real, action)
        rows, counts = refine_compatible(
            ta, split_node, new_leaf, self.rows, prep.next_bits, prep.next_real
        )
        width = self.rows.shape[1]
        top = int(jnp.max(counts))
        if top > width:
            width = _bucket(top, width)
        return Assignment(leaf, rows[:, :width], self.leaf_capacity)


def full_compatible(tree: JointTree, bits, real, max_compat: int = 16):
    """Compatible sets (Eq. 14) of a batch of percepts from scratch: ``rows int32[n, M]``.

    ``M`` (the padded list width) doubles until no percept overflows it.
    """
    ta = tree.as_arrays()
    cap = stack_capacity(tree.depth())
    while True:
        rows, counts = compatible_leaves(ta, bits, real, cap, max_compat)
        top = int(jnp.max(counts))
        if top <= max_compat:
            return rows
        max_compat = _bucket(top, max_compat)


# ------------------------------------------------------------------------ shared pieces
def search_segments(prep, config: RLJCConfig, evaluation: Evaluation, action, **switches):
    """The split search of ``evaluation``'s residual segments (one jitted call)."""
    entries = None if prep.entry_word is None else (prep.entry_sample, prep.entry_word)
    return choose_splits(
        evaluation.residual,
        evaluation.segment,
        prep.bits,
        prep.real,
        action,
        num_segments=evaluation.num_segments,
        vocab_size=prep.vocab_size,
        tau=jnp.float32(config.tau),
        alpha=jnp.float32(config.alpha),
        min_leaf_size=jnp.float32(config.min_leaf_size),
        percept_splits=switches.get("percept_splits", config.percept_splits),
        action_splits=switches.get("action_splits", config.action_splits),
        bonferroni=config.bonferroni,
        entries=entries,
        chunk=chunk_for(evaluation.n_aliased_segments, prep.vocab_size, evaluation.num_segments),
    )


CHOICE_FIELDS = ("count", "variance", "aliased", "accept", "kind", "index", "threshold", "score")
"""The fields of a SplitChoice the host reads (one transfer per iteration)."""


def select_best(score: np.ndarray, candidates: np.ndarray, room: int) -> np.ndarray:
    """The candidate ids to split, ascending: all of them, or the ``room`` best scores (ties:
    lower id) when room limits them."""
    ids = np.flatnonzero(candidates)
    if len(ids) > room:
        keep = np.lexsort((ids, -score[ids]))[: max(room, 0)]
        ids = np.sort(ids[keep])
    return ids


def grow(tree: JointTree, values: np.ndarray, decisions: list[Decision]):
    """Split ``tree`` in place; the new leaves start from their parent's values (a warm start).

    Returns ``(values, split_node int32[Lc], new_leaf int32[Lc])`` for :meth:`Assignment.refine`.
    """
    split_node = np.full(tree.leaf_capacity, -1, np.int32)
    for d in decisions:
        split_node[d.leaf] = tree.node_of_leaf[d.leaf]
    new_leaf = np.zeros(tree.leaf_capacity, np.int32)
    for d in decisions:
        _, new = tree.split(d.leaf, d.kind, d.index, d.threshold)
        if new_leaf.shape[0] < tree.leaf_capacity:  # capacity doubled (recomputed anyway)
            new_leaf = np.concatenate(
                [new_leaf, np.zeros(tree.leaf_capacity - new_leaf.shape[0], np.int32)]
            )
        new_leaf[d.leaf] = new
        if values.shape[0] < tree.leaf_capacity:
            pad = np.zeros((tree.leaf_capacity - values.shape[0],) + values.shape[1:], values.dtype)
            values = np.concatenate([values, pad])
        values[new] = values[d.leaf]
    return values, split_node, new_leaf


def progress_line(s: IterationStats) -> str:
    return (
        f"iter {s.iteration:4d}  classes {s.n_leaves:5d}  aliased {s.n_aliased:5d}  "
        f"splits {s.splits_percept:4d} percept / {s.splits_action:4d} action  "
        f"fqi {s.fqi_iterations:4d}  resvar {s.residual_variance:9.4g}  {s.seconds:6.2f}s"
    )


# ------------------------------------------------------------------------ the loop
def run(
    learner: Learner,
    values: np.ndarray,
    history: list,
    config: RLJCConfig,
    *,
    callback: Callable | None = None,
    verbose: bool = False,
):
    """Iterate evaluate / search / decide / grow until no split is made; returns the model."""
    tree = learner.tree
    while True:
        k = len(history)
        t0 = time.perf_counter()
        times = {}
        evaluation = learner.evaluate(values)  # ends with one transfer of its scalars
        t1 = time.perf_counter()
        times["evaluate"] = t1 - t0
        choice = learner.search(evaluation)
        host = jax.device_get({f: getattr(choice, f) for f in CHOICE_FIELDS})
        values = np.array(evaluation.values)
        t2 = time.perf_counter()
        times["split"] = t2 - t1
        n_leaves = tree.n_leaves
        decisions, n_aliased = learner.decide(host, config.max_leaves - n_leaves)
        if k >= config.max_iterations:
            decisions = []
        count, variance = host["count"], host["variance"]
        values, split_node, new_leaf = grow(tree, values, decisions)
        t3 = time.perf_counter()
        times["grow"] = t3 - t2
        if decisions:
            learner.refine(split_node, new_leaf)  # dispatched; the next evaluate waits on it
        times["assign"] = time.perf_counter() - t3
        stats = IterationStats(
            iteration=k,
            n_leaves=n_leaves,
            n_aliased=n_aliased,
            splits_percept=sum(d.kind in (BIT, REAL) for d in decisions),
            splits_action=sum(d.kind == ACTION for d in decisions),
            fqi_iterations=evaluation.fqi_iterations,
            fqi_delta=evaluation.fqi_delta,
            residual_variance=float((count * variance).sum() / max(count.sum(), 1.0)),
            n_groups=evaluation.n_groups,
            seconds=time.perf_counter() - t0,
            stage_seconds=times,
        )
        history.append(stats)
        if verbose:
            print(progress_line(stats), flush=True)
        complete = not decisions
        model = learner.snapshot(values, list(history), complete, evaluation)
        if callback is not None:
            callback(model)
        if complete:
            return model
