"""The outer loop J_0, J_1, ... shared by RLJC and RLVC (paper sections 2 and 3).

One iteration ``k``, whatever the learner:

1. ``step``: Fitted Q Iteration on the current tree to convergence, then the Bellman
   residuals (Eqs. 8, 16, 17), then the split search of the residuals' segments to a
   :class:`~rljc_jax.splits.SplitChoice` (t-test included), all on the device, read back in
   one transfer (:func:`search_segments`, :func:`read_choice`);
2. ``decide``: the splits to make, on the host, from that copy of the choice;
3. grow the tree by those splits (host: the tree's counters and arrays), then ``refine`` the
   per-sample :class:`Assignment` and warm-start the new leaves' values (one jitted call);
4. ``snapshot``: the model in progress, for the callback (checkpoints) and the result.

The loop stops when an iteration makes no split (or at ``max_iterations``). A learner is a
small object with those four methods (:class:`Learner`); RLJC (``rljc.py``) and RLVC
(``rlvc.py``) are the two there are. ``docs/design.md`` §5 draws the data flow.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from ._jit import quick_jit, search_jit
from .splits import (
    SplitChoice,
    bit_search,
    choose_splits,
    entry_blocks,
    fit_chunk,
    refine_orders,
    segment_orders,
    threshold_columns,
)
from .tree import ACTION, BIT, REAL, JointTree, stack_capacity, unpack_tree
from .tree_growth import refine_compatible, refine_leaves
from .types import IterationStats, RLJCConfig
from .walks import assign_leaves, compatible_leaves

__all__ = [
    "Assignment",
    "Scalars",
    "Decision",
    "Evaluation",
    "Learner",
    "initial_capacity",
    "progress_line",
    "run",
    "search_segments",
    "select_best",
    "stacked_columns",
]


class Decision(NamedTuple):
    """One split of one iteration: replace leaf ``leaf`` by the test ``(kind, index, t)``."""

    leaf: int
    kind: int
    index: int  # type: ignore[assignment]  # the test's column (shadows tuple.index)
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
    extra: dict = dataclasses.field(default_factory=dict)  # learner-specific device arrays


class Learner(Protocol):
    """What the loop needs of a learner (see the module docstring)."""

    tree: JointTree

    def step(self, values: jax.Array) -> tuple[Evaluation, dict]: ...

    def decide(self, choice: dict, room: int) -> tuple[list[Decision], int]: ...

    def refine(self, values: jax.Array, split_node: np.ndarray, new_leaf: np.ndarray): ...

    def snapshot(self, values: np.ndarray, history: list, complete: bool, evaluation): ...


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Scalars:
    """The config's numbers as device scalars, made once per fit (not once per kernel call)."""

    gamma: jax.Array
    fqi_tol: jax.Array  # fqi_tol * the reward scale
    fqi_max_iter: jax.Array
    tau: jax.Array
    alpha: jax.Array
    min_leaf_size: jax.Array
    action_alpha: jax.Array | None  # None: one gate for percept and action tests

    @classmethod
    def of(cls, config: RLJCConfig, reward_scale: float) -> Scalars:
        f32 = np.float32
        return cls(*jax.device_put((
            f32(config.gamma), f32(config.fqi_tol * reward_scale), np.int32(config.fqi_max_iter),
            f32(config.tau), f32(config.alpha), f32(config.min_leaf_size),
            None if config.action_alpha is None else f32(config.action_alpha),
        )))  # fmt: skip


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
    splits in place of being recomputed:

    - ``leaf: int32[n]``, the leaf of every ``(s_t, a_t)``, and ``segment: int32[n]``, its
      split-search segment: ``leaf * m + cell_action`` (RLVC: the (class, action) cell of
      Eq. 9, ``cell_action`` the action id; RLJC: ``m = 1``, ``cell_action`` None, the leaf);
    - ``rows: int32[n, M]``, the compatible set (Eq. 14) of every ``s_{t+1}``, sorted, padded
      with the leaf capacity. For a percept-only tree (RLVC) it is the one leaf of ``s_{t+1}``
      (``M = 1``). ``overflow`` (a device bool) says that the last refinement needed more than
      ``M`` columns: :meth:`widen` recomputes the rows wider;
    - ``orders: int32[c, n]``, per threshold column of the split search, the samples sorted by
      (segment, value) (``splits.segment_orders``), or None when there is no such column.
    """

    leaf: jax.Array
    rows: jax.Array
    segment: jax.Array
    orders: jax.Array | None
    overflow: jax.Array
    leaf_capacity: int
    m: int
    cell_action: jax.Array | None

    @classmethod
    def compute(cls, prep, tree: JointTree, action, width: int, columns, m=1, cell_action=None):
        """From scratch; ``width`` is the starting row width (it doubles when too small),
        ``columns: float32[n, c]`` the threshold columns (or None)."""
        if tree.n_leaves == 1:  # the root: one leaf, every compatible set {0} (no walk)
            rows = np.full((prep.n, width), tree.leaf_capacity, np.int32)
            rows[:, 0] = 0
            leaf, rows = jax.device_put((np.zeros(prep.n, np.int32), rows))
        else:
            ta = tree.as_arrays()
            leaf = assign_leaves(ta, prep.walk_bits, prep.real, action)
            rows = full_compatible(tree, prep.walk_next_bits, prep.next_real, max_compat=width)
        segment = _segments(leaf, cell_action, m)
        orders = None if columns is None else segment_orders(columns, segment)
        overflow = jax.device_put(np.zeros((), bool))
        return cls(leaf, rows, segment, orders, overflow, tree.leaf_capacity, m, cell_action)

    def refine(self, prep, tree: JointTree, action, columns, split_node, new_leaf, values):
        """Apply one iteration's splits (``split_node[l]`` = node that replaced leaf ``l``,
        ``new_leaf[l]`` the id of its false child) in one jitted call; the new leaves' values
        start from their parent's (a warm start). Returns ``(assignment, values)``."""
        if tree.leaf_capacity != self.leaf_capacity:  # capacity doubled: sentinels changed
            width = self.rows.shape[1]
            again = Assignment.compute(prep, tree, action, width, columns, self.m, self.cell_action)
            pad = [(0, tree.leaf_capacity - values.shape[0])] + [(0, 0)] * (values.ndim - 1)
            return again, _warm_start(jnp.pad(values, pad), *jax.device_put((split_node, new_leaf)))
        packed = jax.device_put(tree.packed(split_node, new_leaf))  # one transfer
        leaf, rows, segment, orders, values, overflow = _refine_step(
            packed, self.leaf, self.rows, self.segment, self.orders, values,
            prep.walk_bits, prep.real, action, prep.walk_next_bits, prep.next_real,
            self.cell_action, m=self.m, capacity=tree.capacity, action_dim=tree.full_low.shape[0],
        )  # fmt: skip
        refined = Assignment(
            leaf, rows, segment, orders, overflow, self.leaf_capacity, self.m, self.cell_action
        )
        return refined, values

    def widen(self, prep, tree: JointTree) -> Assignment:
        """The same assignment with rows recomputed wider (after an ``overflow``)."""
        rows = full_compatible(tree, prep.walk_next_bits, prep.next_real, 2 * self.rows.shape[1])
        return dataclasses.replace(self, rows=rows, overflow=jnp.zeros((), bool))


def _segments(leaf, cell_action, m: int):
    """The search's segment of each interaction: its leaf (RLJC: no program to compile), or
    its (leaf, action cell) pair (RLVC)."""
    return leaf if cell_action is None else _cell_segments(leaf, cell_action, m)


@partial(jax.jit, static_argnames=("m",))
def _cell_segments(leaf, cell_action, m: int):
    return leaf * m + cell_action


@jax.jit
def _warm_start(values, split_node, new_leaf):
    """The false child of every split leaf starts from its parent's values."""
    dest = jnp.where(split_node >= 0, new_leaf, values.shape[0])
    return values.at[dest].set(values[: dest.shape[0]], mode="drop")


@quick_jit(static_argnames=("m", "capacity", "action_dim"))
def _refine_step(packed, leaf, rows, segment, orders, values, bits, real, action, next_bits,
                 next_real, cell_action, *, m: int, capacity: int, action_dim: int):  # fmt: skip
    """One iteration's refinement of an :class:`Assignment` and the values' warm start;
    ``packed`` is the grown tree with ``(split_node, new_leaf)`` (:func:`grow`) after it
    (:meth:`JointTree.packed`)."""
    ta, (split_node, new_leaf) = unpack_tree(packed, capacity, action_dim, n_extra=2)
    leaf = refine_leaves(ta, split_node, new_leaf, leaf, bits, real, action)
    wide, counts = refine_compatible(ta, split_node, new_leaf, rows, next_bits, next_real)
    new_segment = _segments(leaf, cell_action, m)
    if orders is not None:
        segments = ta.node_of_leaf.shape[0] * m  # leaf capacity x cells per leaf
        orders = refine_orders(orders, segment, new_segment, num_segments=segments)
    width = rows.shape[1]
    overflow = jnp.max(counts) > width
    values = _warm_start(values, split_node, new_leaf)
    return leaf, wide[:, :width], new_segment, orders, values, overflow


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
def search_segments(
    prep, config: RLJCConfig, scalars: Scalars, residual, segment, num_segments: int, action,
    orders, extra, percept_splits: bool | None = None, action_splits: bool | None = None,
):  # fmt: skip
    """The split search of the residuals' segments as one jitted call, dispatched (nothing
    read): the BIT passes (``splits.bit_search``, ``splits.fit_chunk`` aliased segments a pass,
    their number counted on the device) then ``choose_splits`` (the rest, t-test included).
    Returns the host's fields of the choice (``CHOICE_FIELDS``) and ``extra: float32[k]`` (the
    evaluation's scalars) packed into one array for :func:`read_choice`: one transfer per
    iteration. The switches default to the config's."""
    percept_splits = config.percept_splits if percept_splits is None else percept_splits
    action_splits = config.action_splits if action_splits is None else action_splits
    has_bits = percept_splits and prep.entry_word is not None and prep.vocab_size > 0
    blocks = 1  # the scatter in cache-sized blocks: on the CPU, entries on one device
    if has_bits and jax.default_backend() == "cpu":
        if len(prep.entry_sample.sharding.device_set) == 1:
            blocks = entry_blocks(prep.entry_sample.shape[0])
    return _search(
        residual, segment, (prep.entry_sample, prep.entry_word) if has_bits else None,
        prep.bits, prep.real, action, orders, scalars.tau, scalars.alpha,
        scalars.min_leaf_size, scalars.action_alpha, extra,
        num_segments=num_segments, vocab_size=prep.vocab_size,
        chunk=fit_chunk(prep.vocab_size, num_segments) if has_bits else 0, blocks=blocks,
        percept_splits=percept_splits, action_splits=action_splits,
        bonferroni=config.bonferroni,
    )  # fmt: skip


@search_jit(static_argnames=("num_segments", "vocab_size", "chunk", "blocks", "percept_splits",
                             "action_splits", "bonferroni"))  # fmt: skip
def _search(residual, segment, entries, bits, real, action, orders, tau, alpha, min_leaf_size,
            action_alpha, extra, *, num_segments: int, vocab_size: int, chunk: int, blocks: int,
            percept_splits: bool, action_splits: bool, bonferroni: bool):  # fmt: skip
    bit = None
    if chunk:
        bit = bit_search(
            residual, segment, entries, num_segments=num_segments, vocab_size=vocab_size,
            tau=tau, min_leaf_size=min_leaf_size, chunk=chunk, blocks=blocks,
        )  # fmt: skip
    choice = choose_splits(
        residual, segment, bits, real, action, num_segments=num_segments,
        vocab_size=vocab_size, tau=tau, alpha=alpha, min_leaf_size=min_leaf_size,
        percept_splits=percept_splits, action_splits=action_splits, bonferroni=bonferroni,
        bit=bit, orders=orders, action_alpha=action_alpha,
    )  # fmt: skip
    return jnp.concatenate([_pack(choice).reshape(-1), extra.astype(jnp.float32)])


@partial(jax.jit, static_argnames=("percept_splits", "action_splits"))
def stacked_columns(real, action, percept_splits: bool, action_splits: bool):
    """The split search's threshold columns as one ``float32[n, c]`` array (None if c = 0);
    jitted: one small program per fit, where the eager slices and stack compiled two."""
    columns = threshold_columns(real, action, percept_splits, action_splits)
    return jnp.stack([c for _, _, c in columns], axis=1) if columns else None


CHOICE_FIELDS = ("count", "variance", "aliased", "accept", "kind", "index", "threshold", "score")
"""The fields of a SplitChoice the host reads."""


def _pack(choice: SplitChoice):
    """The host's fields of a choice as one ``float32[8, S]`` array: one transfer, not eight
    (every value is exact in float32: ids and counts stay far below 2^24)."""
    return jnp.stack([getattr(choice, f).astype(jnp.float32) for f in CHOICE_FIELDS])


def read_choice(packed: jax.Array, num_segments: int) -> tuple[dict, np.ndarray]:
    """The host copy of a packed search (:func:`search_segments`, one device -> host
    transfer): the choice's ``CHOICE_FIELDS`` and the extra scalars packed with them."""
    host = np.asarray(packed)
    size = len(CHOICE_FIELDS) * num_segments
    fields = host[:size].reshape(len(CHOICE_FIELDS), num_segments)
    out = dict(zip(CHOICE_FIELDS, fields, strict=True))
    for f in ("kind", "index"):
        out[f] = out[f].astype(np.int32)
    for f in ("aliased", "accept"):
        out[f] = out[f] > 0
    return out, host[size:]


def select_best(score: np.ndarray, candidates: np.ndarray, room: int) -> np.ndarray:
    """The candidate ids to split, ascending: all of them, or the ``room`` best scores (ties:
    lower id) when room limits them."""
    ids = np.flatnonzero(candidates)
    if len(ids) > room:
        keep = np.lexsort((ids, -score[ids]))[: max(room, 0)]
        ids = np.sort(ids[keep])
    return ids


def grow(tree: JointTree, decisions: list[Decision]):
    """Split ``tree`` in place (host); the new leaf ids grow with the split leaves' ids.

    Returns ``(split_node int32[Lc], new_leaf int32[Lc])`` for :meth:`Assignment.refine`.
    """
    split_node = np.full(tree.leaf_capacity, -1, np.int32)
    new_leaf = np.zeros(tree.leaf_capacity, np.int32)
    for d in decisions:
        split_node[d.leaf] = tree.node_of_leaf[d.leaf]
    for d in decisions:
        _, new_leaf[d.leaf] = tree.split(d.leaf, d.kind, d.index, d.threshold)
    if split_node.shape[0] < tree.leaf_capacity:  # capacity doubled
        pad = tree.leaf_capacity - split_node.shape[0]
        split_node = np.concatenate([split_node, np.full(pad, -1, np.int32)])
        new_leaf = np.concatenate([new_leaf, np.zeros(pad, np.int32)])
    return split_node, new_leaf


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
    """Iterate step / decide / grow / refine until no split is made; returns the model.

    ``values`` (host, the warm start) go to the device once; the host reads back, per
    iteration, one packed array (the split choice's ``CHOICE_FIELDS`` and the evaluation's
    scalars), and the values only when a model is handed out (the callback, the result).
    """
    tree = learner.tree
    values_d: jax.Array = jax.device_put(np.asarray(values))
    while True:
        k = len(history)
        t0 = time.perf_counter()
        times = {}
        evaluation, host = learner.step(values_d)  # one transfer: the choice and the scalars
        t2 = time.perf_counter()
        times["step"] = t2 - t0
        n_leaves = tree.n_leaves
        decisions, n_aliased = learner.decide(host, config.max_leaves - n_leaves)
        if k >= config.max_iterations:
            decisions = []
        split_node, new_leaf = grow(tree, decisions)
        t3 = time.perf_counter()
        times["grow"] = t3 - t2
        values_d = evaluation.values
        if decisions:  # dispatched; the next evaluate waits on it
            values_d = learner.refine(values_d, split_node, new_leaf)
        times["assign"] = time.perf_counter() - t3
        count, variance = host["count"], host["variance"]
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
        if callback is not None or complete:
            model = learner.snapshot(np.array(values_d), list(history), complete, evaluation)
            if callback is not None:
                callback(model)
            if complete:
                return model
