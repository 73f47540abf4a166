"""RLJC's outer loop J_0, J_1, ... (paper section 3) and the fitted model.

Each outer iteration ``k``: group the next percepts by compatible set (Eq. 14), run Fitted Q
Iteration to convergence (Eq. 16), compute the Bellman residuals (Eq. 17) and split every
aliased class that has a significant candidate (section 3.4). All per-sample work runs in
jitted kernels; only the growth of the tree runs on the host. What keeps an iteration cheap:

- the node capacity is sized once from the data (``n / min_leaf_size`` leaves at most, capped
  by ``max_leaves``), so kernel shapes do not change while the tree grows;
- the leaf of every interaction and the compatible set of every next percept are *refined*
  after each round of splits (``_Assignment.refine``) instead of recomputed from the root;
- FQI iterates on per-leaf aggregates (``fqi.build_problem``), not on samples;
- the split search scores only the aliased classes, packed into a few segments, and the t-test
  runs once per iteration on a fixed shape.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np

from . import _prep
from .fqi import build_problem, fqi, group_by_compatible_set, residuals
from .splits import accept_splits, choose_splits, segment_stats
from .tree import (
    ACTION,
    BIT,
    REAL,
    JointTree,
    assign_leaves,
    best_compatible,
    compatible_leaves,
    refine_compatible,
    refine_leaves,
    stack_capacity,
)
from .types import RLJCConfig, Transitions

__all__ = ["fit", "RLJCModel", "IterationStats"]

FORMAT = "rljc_jax.RLJCModel"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class IterationStats:
    """What one outer iteration did (one entry of ``model.history``)."""

    iteration: int
    n_leaves: int  # joint classes of J_k
    n_aliased: int  # classes whose residual variance exceeds tau
    splits_percept: int  # splits made on BIT / REAL features
    splits_action: int  # splits made on ACTION features
    fqi_iterations: int
    fqi_delta: float  # last max |r_{i+1} - r_i|
    residual_variance: float  # pooled within-class variance of the residuals
    n_groups: int  # distinct compatible sets among the next percepts
    seconds: float
    stage_seconds: dict = field(default_factory=dict)  # assign, compatible, fqi, split, grow


def _bucket(x: int, lo: int) -> int:
    return max(lo, 1 << (max(int(x), 1) - 1).bit_length())


def _bucket4(x: int) -> int:
    """Powers of four from 256: few group-count buckets, so few FQI recompilations."""
    b = 256
    while b < x:
        b *= 4
    return b


def full_compatible(tree: JointTree, bits, real, max_compat: int = 16):
    """Compatible sets (Eq. 14) of a batch of percepts from scratch: ``(rows[n, M], M)``.

    ``M`` (the padded list width) doubles until no percept overflows it.
    """
    ta = tree.as_arrays()
    cap = stack_capacity(tree.depth())
    while True:
        rows, counts = compatible_leaves(ta, bits, real, cap, max_compat)
        top = int(jnp.max(counts))
        if top <= max_compat:
            return rows, max_compat
        max_compat = _bucket(top, max_compat)


def compatible_groups(tree: JointTree, bits, real, max_compat: int = 16):
    """Compatible sets of a batch of percepts, grouped: ``(group[n], table[G, M], G, M)``."""
    rows, max_compat = full_compatible(tree, bits, real, max_compat)
    group, table, n_groups = group_by_compatible_set(rows)
    return group, table, int(n_groups), max_compat


@dataclass
class _Assignment:
    """Per-sample structure of the current tree, kept on the device and updated in place of
    being recomputed: the leaf of every (s_t, a_t) and the compatible set of every s_{t+1}."""

    leaf: jax.Array  # int32[n]
    rows: jax.Array  # int32[n, M], sorted, padded with the leaf capacity
    leaf_capacity: int

    @classmethod
    def compute(cls, prep, tree: JointTree) -> _Assignment:
        leaf = assign_leaves(tree.as_arrays(), prep.bits, prep.real, prep.action)
        rows, _ = full_compatible(tree, prep.next_bits, prep.next_real, max_compat=32)
        return cls(leaf, rows, tree.leaf_capacity)

    def refine(self, prep, tree: JointTree, split_node: np.ndarray, new_leaf: np.ndarray):
        """Apply one iteration's splits (``split_node[l]`` = node that replaced leaf ``l``)."""
        if tree.leaf_capacity != self.leaf_capacity:  # capacity doubled: sentinels changed
            return _Assignment.compute(prep, tree)
        ta = tree.as_arrays()
        split_node, new_leaf = jnp.asarray(split_node), jnp.asarray(new_leaf)
        leaf = refine_leaves(ta, split_node, new_leaf, self.leaf, prep.bits, prep.real, prep.action)
        rows, counts = refine_compatible(
            ta, split_node, new_leaf, self.rows, prep.next_bits, prep.next_real
        )
        width = self.rows.shape[1]
        top = int(jnp.max(counts))
        if top > width:
            width = _bucket(top, width)
        return _Assignment(leaf, rows[:, :width], self.leaf_capacity)


@dataclass
class _Kernels:
    """Per-iteration results on the device."""

    leaf: jax.Array
    next_group: jax.Array
    table: jax.Array
    r: jax.Array
    sweeps: int
    delta: float
    res: jax.Array
    n_groups: int


def _evaluate_tree(prep, tree: JointTree, r0, config: RLJCConfig, assignment: _Assignment):
    """Compatible groups, FQI and residuals for one tree (timed per stage)."""
    times = {}
    t = time.perf_counter()
    leaf = assignment.leaf
    group, table, n_groups = group_by_compatible_set(assignment.rows)
    n_groups = int(n_groups)
    times["compatible"] = time.perf_counter() - t
    t = time.perf_counter()
    g_cap = min(_bucket4(n_groups), table.shape[0])
    problem = build_problem(
        leaf,
        group,
        table,
        prep.reward,
        prep.done,
        n_leaves_cap=tree.leaf_capacity,
        n_groups_cap=g_cap,
    )
    tol = jnp.float32(config.fqi_tol * prep.reward_scale)
    r, sweeps, delta = fqi(problem, r0, jnp.float32(config.gamma), tol, config.fqi_max_iter)
    res = residuals(
        r, leaf, group, problem.group_leaves, prep.reward, prep.done, jnp.float32(config.gamma)
    )
    sweeps, delta = int(sweeps), float(delta)
    times["fqi"] = time.perf_counter() - t
    out = _Kernels(leaf, group, problem.group_leaves, r, sweeps, delta, res, n_groups)
    return out, times


def _initial_capacity(n: int, config: RLJCConfig) -> int:
    """Node capacity that holds every tree the data allows, so that growing the tree does not
    change kernel shapes (a leaf needs ``min_leaf_size`` interactions; at most ``max_leaves``).
    """
    leaves = min(config.max_leaves, max(1, n // max(1, config.min_leaf_size)))
    return max(64, 2 * (1 << (leaves - 1).bit_length()))


@partial(jax.jit, static_argnames=("num_segments",))
def _aliased(res, leaf, tau, min_leaf_size, num_segments: int):
    count, _, _, sse = segment_stats(res, leaf, num_segments)
    variance = sse / jnp.maximum(count, 1.0)
    return count, variance, (variance > tau) & (count >= 2.0 * min_leaf_size)


def split_aliased_segments(
    prep,
    config: RLJCConfig,
    res,
    segment,
    num_segments: int,
    action,
    *,
    percept_splits: bool | None = None,
    action_splits: bool | None = None,
) -> SimpleNamespace:
    """Split search restricted to the aliased segments (section 3.4), as host arrays of shape
    ``[num_segments]``.

    A segment is a joint class for RLJC (``segment = leaf``, ``action`` the continuous
    actions) and a (perceptual class, action) pair for RLVC (``segment = leaf * m + a``,
    ``action=None``). The aliased segments are packed into ``A`` consecutive segments (``A``
    bucketed to a power of two from 64, the rest of the data in one ignored segment), so the
    ``(segment, word)`` accumulators cost ``O(A * vocabulary)`` instead of
    ``O(num_segments * vocabulary)``; the t-test then runs on the fixed ``[num_segments]``
    shape (compiled once per fit). ``percept_splits`` / ``action_splits`` default to the
    config's.
    """
    percept_splits = config.percept_splits if percept_splits is None else percept_splits
    action_splits = config.action_splits if action_splits is None else action_splits
    count, variance, aliased = _aliased(
        res, segment, jnp.float32(config.tau), jnp.float32(config.min_leaf_size), num_segments
    )
    aliased = np.asarray(aliased)
    out = SimpleNamespace(
        count=np.asarray(count),
        variance=np.asarray(variance),
        aliased=aliased,
        accept=np.zeros(num_segments, bool),
        kind=np.zeros(num_segments, np.int32),
        index=np.zeros(num_segments, np.int32),
        threshold=np.zeros(num_segments, np.float32),
        score=np.zeros(num_segments, np.float32),
        p_value=np.ones(num_segments, np.float32),
    )
    ids = np.flatnonzero(aliased)
    if len(ids) == 0:
        return out
    # aliased segments per call: a power of two in [SPLIT_CHUNK, MAX_SPLIT_CHUNK] (a few
    # compilations per fit); more are done in chunks (each pass is O(entries + n))
    a_cap = min(
        max(SPLIT_CHUNK, _bucket(len(ids), SPLIT_CHUNK)), _max_chunk(prep.vocab_size), num_segments
    )
    entries = None if prep.entry_word is None else (prep.entry_sample, prep.entry_word)
    fields = (
        "accept",
        "n_true",
        "count",
        "mean_diff",
        "within_ss",
        "n_candidates",
        "kind",
        "index",
        "threshold",
        "score",
    )
    parts = {k: [] for k in fields}
    for start in range(0, len(ids), a_cap):
        chunk = ids[start : start + a_cap]
        slot = np.full(num_segments, a_cap, np.int32)
        slot[chunk] = np.arange(len(chunk), dtype=np.int32)
        choice = choose_splits(
            res,
            jnp.asarray(slot)[segment],
            prep.bits,
            prep.real,
            action,
            num_segments=a_cap + 1,
            vocab_size=prep.vocab_size,
            tau=config.tau,
            alpha=config.alpha,
            min_leaf_size=config.min_leaf_size,
            percept_splits=percept_splits,
            action_splits=action_splits,
            bonferroni=config.bonferroni,
            with_test=False,
            entries=entries,
        )
        for k in fields:
            parts[k].append(np.asarray(getattr(choice, k))[: len(chunk)])
    # scatter the packed segments back (host: small arrays of varying length), then t-test on
    # the fixed [num_segments] shape, compiled once per fit
    packed = {k: np.concatenate(v) for k, v in parts.items()}

    def scatter(x):
        full = np.zeros(num_segments, x.dtype)
        full[ids] = x
        return full

    p, accept = _accept(
        scatter(packed["accept"]),
        scatter(packed["n_true"]),
        scatter(packed["count"] - packed["n_true"]),
        scatter(packed["mean_diff"]),
        scatter(packed["within_ss"]),
        scatter(packed["n_candidates"]),
        np.float32(config.alpha),
        config.bonferroni,
    )
    for name in ("kind", "index", "threshold", "score"):
        getattr(out, name)[ids] = packed[name]
    out.p_value, out.accept = np.asarray(p), np.asarray(accept) & aliased
    return out


_accept = jax.jit(accept_splits, static_argnames=("bonferroni",))
SPLIT_CHUNK = 128  # smallest number of aliased segments scored per call of the split kernel
MAX_SPLIT_CHUNK = 4096  # most aliased segments per call ((segment, word) accumulators)
ACCUMULATOR_BUDGET = 1 << 24  # (segment, word) cells per call: 128 MiB of float32 pairs


def _max_chunk(vocab_size: int) -> int:
    """Aliased segments per call: at most ``MAX_SPLIT_CHUNK`` and the accumulator budget (a power
    of two, at least ``SPLIT_CHUNK``); the flat ``segment * vocab + word`` index stays in int32.
    """
    cap = MAX_SPLIT_CHUNK
    while cap > SPLIT_CHUNK and (cap + 1) * max(vocab_size, 1) > ACCUMULATOR_BUDGET:
        cap //= 2
    if (cap + 1) * max(vocab_size, 1) >= 2**31:
        raise ValueError(f"vocabulary of {vocab_size} words is too large for the split search")
    return cap


def _select(choice, n_leaves: int, room: int) -> list[int]:
    """Leaves to split: accepted ones, best scores first when ``room`` limits them."""
    accept = choice.accept[:n_leaves]
    leaves = np.flatnonzero(accept)
    if len(leaves) > room:
        score = choice.score[leaves]
        keep = np.lexsort((leaves, -score))[:room]  # score descending, then leaf id
        leaves = np.sort(leaves[keep])
    return [int(x) for x in leaves]


def _grow(tree: JointTree, r: np.ndarray, decisions):
    """Apply ``decisions = [(leaf, kind, index, threshold)]``; new leaves inherit values.

    Returns the values and ``new_leaf[l]``, the false child's leaf id of each split leaf.
    """
    new_leaf = np.zeros(tree.leaf_capacity, np.int32)
    for leaf, kind, index, threshold in decisions:
        _, new = tree.split(leaf, kind, index, threshold)
        if new_leaf.shape[0] < tree.leaf_capacity:
            new_leaf = np.concatenate(
                [new_leaf, np.zeros(tree.leaf_capacity - new_leaf.shape[0], np.int32)]
            )
        new_leaf[leaf] = new
        if r.shape[0] < tree.leaf_capacity:
            r = np.concatenate(
                [r, np.zeros((tree.leaf_capacity - r.shape[0],) + r.shape[1:], r.dtype)]
            )
        r[new] = r[leaf]
    return r, new_leaf


def apply_splits(prep, tree: JointTree, r: np.ndarray, decisions, assignment, times: dict):
    """Grow the tree by one iteration's decisions and refine the per-sample assignment
    (``_Assignment`` for RLJC, ``rlvc._Leaves`` for RLVC); records ``grow``/``assign`` times."""
    t = time.perf_counter()
    split_node = np.full(tree.leaf_capacity, -1, np.int32)
    for leaf, *_ in decisions:
        split_node[leaf] = tree.node_of_leaf[leaf]
    r, new_leaf = _grow(tree, r, decisions)
    times["grow"] = time.perf_counter() - t
    t = time.perf_counter()
    if decisions:
        assignment = assignment.refine(prep, tree, split_node, new_leaf)
        jax.block_until_ready([v for v in vars(assignment).values() if isinstance(v, jax.Array)])
    times["assign"] = time.perf_counter() - t
    return r, assignment


def fit(
    data: Transitions,
    config: RLJCConfig | None = None,
    action_low=None,
    action_high=None,
    *,
    callback: Callable[[RLJCModel], None] | None = None,
    resume: RLJCModel | None = None,
    verbose: bool = False,
) -> RLJCModel:
    """Learn a joint classifier and its optimal Q function from interactions (RLJC).

    Args:
      data: the database ``<s_t, a_t, r_{t+1}, s_{t+1}, done>``, ``action: float32[n, a]``.
      config: hyper-parameters (default ``RLJCConfig()``).
      action_low, action_high: the action box, ``float[a]`` each (default: the data's range).
        Every action of the data must lie inside it; the policy never leaves it.
      callback: called after every outer iteration with the model in progress (its tree is
        J_{k+1}, its values the warm start); save it to checkpoint a run.
      resume: a model in progress (from ``callback`` or :func:`rljc_jax.load`) to continue;
        the result equals that of an uninterrupted run.
      verbose: print one line per outer iteration.
    """
    config = RLJCConfig() if config is None else config
    if not isinstance(config, RLJCConfig):
        raise TypeError(f"config must be an RLJCConfig, got {type(config).__name__}")
    prep, host = _prep.prepare(data, discrete=False)
    low, high = _prep.check_action_bounds(host.action, action_low, action_high)

    if resume is not None:
        _check_resume(resume, prep, low, high)
        tree, r, history = resume.tree.copy(), np.array(resume.values), list(resume.history)
    else:
        tree = JointTree.root(low, high, capacity=_initial_capacity(prep.n, config))
        r = np.zeros(tree.leaf_capacity, np.float32)
        r[0] = float(np.mean(host.reward))
        history = []
    assignment = _Assignment.compute(prep, tree)
    while True:
        k = len(history)
        t0 = time.perf_counter()
        out, times = _evaluate_tree(prep, tree, jnp.asarray(r), config, assignment)
        t_split = time.perf_counter()
        choice = split_aliased_segments(
            prep, config, out.res, out.leaf, tree.leaf_capacity, prep.action
        )
        r = np.array(out.r)
        times["split"] = time.perf_counter() - t_split
        room = config.max_leaves - tree.n_leaves
        last = k >= config.max_iterations
        chosen = [] if last else _select(choice, tree.n_leaves, room)
        kind, index, threshold = choice.kind, choice.index, choice.threshold
        decisions = [(l, int(kind[l]), int(index[l]), float(threshold[l])) for l in chosen]
        n_leaves = tree.n_leaves
        count, var = choice.count[:n_leaves], choice.variance[:n_leaves]
        stats = IterationStats(
            iteration=k,
            n_leaves=n_leaves,
            n_aliased=int(choice.aliased[:n_leaves].sum()),
            splits_percept=sum(d[1] in (BIT, REAL) for d in decisions),
            splits_action=sum(d[1] == ACTION for d in decisions),
            fqi_iterations=out.sweeps,
            fqi_delta=out.delta,
            residual_variance=float((count * var).sum() / max(count.sum(), 1.0)),
            n_groups=out.n_groups,
            seconds=0.0,
        )
        r, assignment = apply_splits(prep, tree, r, decisions, assignment, times)
        stats = dataclasses.replace(stats, seconds=time.perf_counter() - t0, stage_seconds=times)
        history.append(stats)
        if verbose:
            print(_progress_line(stats), flush=True)
        done = not decisions
        model = RLJCModel(
            tree=tree.copy(),
            values=r.copy(),
            config=config,
            action_low=low,
            action_high=high,
            vocab_size=prep.vocab_size,
            real_dim=prep.real_dim,
            has_bits=prep.bits is not None,
            history=list(history),
            complete=done,
        )
        if callback is not None:
            callback(model)
        if done:
            return model


def _progress_line(s: IterationStats) -> str:
    return (
        f"iter {s.iteration:4d}  classes {s.n_leaves:5d}  aliased {s.n_aliased:5d}  "
        f"splits {s.splits_percept:4d} percept / {s.splits_action:4d} action  "
        f"fqi {s.fqi_iterations:4d}  resvar {s.residual_variance:9.4g}  {s.seconds:6.2f}s"
    )


def _check_resume(model, prep, low, high):
    if not isinstance(model, RLJCModel):
        raise TypeError(f"resume must be an RLJCModel, got {type(model).__name__}")
    if model.complete:
        raise ValueError("resume: this model is complete; nothing to continue")
    if (
        model.vocab_size != prep.vocab_size
        or model.real_dim != prep.real_dim
        or not np.array_equal(model.action_low, low)
        or not np.array_equal(model.action_high, high)
    ):
        raise ValueError("resume: the checkpoint was made on other data or another action box")


# ------------------------------------------------------------------------------------ model
class TreeModel:
    """Structure counts shared by the RLJC and RLVC models (both hold a ``tree``)."""

    tree: JointTree

    @property
    def n_leaves(self) -> int:
        return self.tree.n_leaves

    @property
    def n_percept_tests(self) -> int:
        return self.tree.n_tests((BIT, REAL))

    @property
    def n_action_tests(self) -> int:
        return self.tree.n_tests((ACTION,))

    def _write(self, path, fmt: str, arrays: dict, meta: dict) -> None:
        """Save the tree, ``arrays`` and the metadata common to both models (atomic)."""
        arrays = {**{f"tree_{k}": getattr(self.tree, k) for k in JointTree.ARRAY_FIELDS}, **arrays}
        meta = {
            "format": fmt,
            "version": FORMAT_VERSION,
            "config": asdict(self.config),
            "vocab_size": self.vocab_size,
            "real_dim": self.real_dim,
            "has_bits": self.has_bits,
            "n_nodes": self.tree.n_nodes,
            "n_leaves": self.tree.n_leaves,
            "complete": self.complete,
            "history": [asdict(h) for h in self.history],
            **meta,
        }
        meta["checksum"] = _checksum(arrays)
        _save_npz(path, arrays, meta)


def _read(path, fmt: str, full_low=None, full_high=None):
    """``(arrays, tree, common model fields)`` of a file written by ``TreeModel._write``."""
    arrays, meta = _load_npz(path, fmt)
    tree = JointTree(
        **{k: arrays[f"tree_{k}"] for k in JointTree.ARRAY_FIELDS},
        full_low=arrays["full_low"] if full_low is None else full_low,
        full_high=arrays["full_high"] if full_high is None else full_high,
        n_nodes=int(meta["n_nodes"]),
        n_leaves=int(meta["n_leaves"]),
    )
    common = dict(
        tree=tree,
        config=RLJCConfig(**meta["config"]),
        vocab_size=int(meta["vocab_size"]),
        real_dim=int(meta["real_dim"]),
        has_bits=bool(meta["has_bits"]),
        history=[IterationStats(**h) for h in meta["history"]],
        complete=bool(meta["complete"]),
    )
    return arrays, meta, common


@dataclass
class RLJCModel(TreeModel):
    """A joint classifier J_k with its piecewise-constant Q function ``r`` (Eq. 13)."""

    tree: JointTree
    values: np.ndarray  # float32[leaf capacity], r[l] for l < n_leaves
    config: RLJCConfig
    action_low: np.ndarray  # float32[a]
    action_high: np.ndarray
    vocab_size: int
    real_dim: int
    has_bits: bool
    history: list = field(default_factory=list)
    complete: bool = True  # False for a checkpoint of a run in progress

    # --------------------------------------------------------------- structure
    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def leaf_values(self) -> np.ndarray:
        """``float32[n_leaves]``: r for every joint class."""
        return self.values[: self.n_leaves].copy()

    # --------------------------------------------------------------- queries
    def _percepts(self, obs, name="obs"):
        return _prep.query_percepts(obs, self.has_bits, self.real_dim, name)

    def leaves(self, obs, action) -> np.ndarray:
        """Joint class J(s, a) of each pair, ``int32[n]``."""
        bits, real, n = self._percepts(obs)
        action = np.asarray(action, np.float32)
        if action.shape != (n, self.action_dim):
            raise ValueError(f"action must have shape ({n}, {self.action_dim}), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError("action contains NaN or inf")
        return np.asarray(assign_leaves(self.tree.as_arrays(), bits, real, jnp.asarray(action)))

    def q(self, obs, action) -> np.ndarray:
        """Q(s, a) = r[J(s, a)], ``float32[n]`` (Eq. 13)."""
        return self.values[self.leaves(obs, action)]

    def value(self, obs) -> np.ndarray:
        """V(s) = max over the compatible classes of r (Eq. 15), ``float32[n]``."""
        bits, real, _ = self._percepts(obs)
        return np.asarray(self.value_fn()(bits, real))

    def act(self, obs) -> np.ndarray:
        """Greedy action ``float32[n, a]``: centre of the best compatible class's action box."""
        bits, real, _ = self._percepts(obs)
        return np.asarray(self.policy_fn()(bits, real))

    def best_leaf(self, obs) -> np.ndarray:
        """The compatible class that attains V(s) (ties: lowest id), ``int32[n]``."""
        bits, real, _ = self._percepts(obs)
        ta = self.tree.as_arrays()
        _, leaf = best_compatible(
            ta, jnp.asarray(self.values), bits, real, stack_capacity(self.tree.depth())
        )
        return np.asarray(leaf)

    def _greedy(self):
        ta = self.tree.as_arrays()
        values = jnp.asarray(self.values)
        cap = stack_capacity(self.tree.depth())
        centre = jnp.asarray(
            np.clip(
                0.5 * (self.tree.action_low + self.tree.action_high),
                self.action_low,
                self.action_high,
            )
        )
        return ta, values, cap, centre

    def value_fn(self):
        """A pure, jittable ``(bits, real) -> float32[n]`` computing Eq. (15)."""
        ta, values, cap, _ = self._greedy()

        def value(bits, real):
            return best_compatible(ta, values, bits, real, cap)[0]

        return value

    def policy_fn(self):
        """A pure, jittable ``(bits, real) -> float32[n, a]`` greedy policy (Eq. 15).

        Compose it with a sensor inside ``jit``/``lax.scan``: the tree is closed over as
        constants.
        """
        ta, values, cap, centre = self._greedy()

        def policy(bits, real):
            _, leaf = best_compatible(ta, values, bits, real, cap)
            return centre[leaf]

        return policy

    # --------------------------------------------------------------- persistence
    def save(self, path) -> None:
        """Write the model to ``path`` (``.npz``; exact round trip with :func:`load`)."""
        self._write(
            path,
            FORMAT,
            {
                "values": self.values,
                "action_low": self.action_low,
                "action_high": self.action_high,
                "full_low": self.tree.full_low,
                "full_high": self.tree.full_high,
            },
            {},
        )


def _checksum(arrays: dict) -> str:
    import hashlib

    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _save_npz(path, arrays: dict, meta: dict) -> None:
    import os
    import tempfile

    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".tmp.npz")
    os.close(fd)
    try:
        with open(tmp, "wb") as f:
            np.savez(f, __meta__=np.array(json.dumps(meta)), **arrays)
        os.replace(tmp, path)  # atomic: an interrupted save never leaves half a file
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _load_npz(path, expected_format: str):
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"{path}: not a readable rljc_jax model file ({e})") from e
    if "__meta__" not in arrays:
        raise ValueError(f"{path}: not an rljc_jax model file (no metadata)")
    try:
        meta = json.loads(str(arrays.pop("__meta__")))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: corrupt metadata ({e})") from e
    known = (FORMAT, "rljc_jax.RLVCModel") if expected_format is None else (expected_format,)
    if meta.get("format") not in known:
        raise ValueError(
            f"{path}: expected a {' or '.join(known)} file, found {meta.get('format')!r}"
        )
    if meta.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported format version {meta.get('version')}")
    if _checksum(arrays) != meta.get("checksum"):
        raise ValueError(f"{path}: checksum mismatch, the file is corrupt")
    return arrays, meta


def load(path):
    """Read a model written by ``RLJCModel.save`` or ``RLVCModel.save``."""
    from .rlvc import FORMAT as RLVC_FORMAT
    from .rlvc import load_rlvc

    _, meta = _load_npz(path, None)
    if meta["format"] == RLVC_FORMAT:
        return load_rlvc(path)
    return load_rljc(path)


def load_rljc(path) -> RLJCModel:
    arrays, _, common = _read(path, FORMAT)
    return RLJCModel(
        values=arrays["values"],
        action_low=arrays["action_low"],
        action_high=arrays["action_high"],
        **common,
    )
