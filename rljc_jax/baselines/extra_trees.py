"""Fitted Q Iteration with Extra-Trees (Ernst, Geurts and Wehenkel 2005), the tree-based
batch RL baseline that RLJC is compared against.

``Q_k`` is an ``sklearn.ensemble.ExtraTreesRegressor`` on the inputs ``(percept, action)``:
the real components and, for visual words, the bag of words as a sparse binary matrix (one
column per word id). Targets ``y_k = r + gamma (1 - done) max_a' Q_{k-1}(s', a')``, the max
taken over a fixed set of candidate actions (:func:`candidate_actions`: cell centres along a
single component, uniform samples from the box otherwise). The greedy policy takes the max over
a finer candidate set; it is exposed to ``jit`` (``policy_fn``) through ``jax.pure_callback``,
so the maze's closed-loop evaluation runs it unchanged.

scikit-learn is an optional dependency: importing this module works without it, fitting says
how to install it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from .. import _prep
from ..models import load_npz, register_format, save_npz
from ..qmodel import PerceptFn
from ..types import PathLike, Percepts, Transitions, validate_percepts, validate_transitions
from ..words import bitmap_rows

__all__ = [
    "ExtraTreesFQI",
    "FlatTrees",
    "candidate_actions",
    "fit_extra_trees",
    "percept_features",
]

INSTALL = 'FQI+Extra-Trees needs scikit-learn: pip install -e ".[baselines]"'


def _sklearn():
    try:
        from sklearn.ensemble import ExtraTreesRegressor
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(INSTALL) from e
    return ExtraTreesRegressor


def candidate_actions(low: ArrayLike, high: ArrayLike, n: int, seed: int = 0) -> np.ndarray:
    """``float32[n, a]`` candidate actions in the box ``[low, high]``: the centres of ``n``
    equal cells for one component, ``n`` uniform samples (from ``seed``) otherwise."""
    low, high = np.asarray(low, np.float64).reshape(-1), np.asarray(high, np.float64).reshape(-1)
    if n < 1:
        raise ValueError(f"candidate_actions: n must be >= 1, got {n}")
    if low.shape[0] == 1:
        centres = low + (np.arange(n) + 0.5) * (high - low) / n
        return centres.reshape(n, 1).astype(np.float32)
    u = np.random.default_rng(seed).random((n, low.shape[0]))
    return (low + u * (high - low)).astype(np.float32)


def percept_features(obs: Percepts, vocab_size: int):
    """The regressor's percept inputs: real components (dense) and/or the bag of words as a
    sparse CSR matrix ``[n, vocab_size]`` (ids at or beyond ``vocab_size`` are dropped)."""
    from scipy import sparse

    parts = []
    if obs.bits is not None:
        bits = np.asarray(obs.bits)
        row, col = np.nonzero((bits >= 0) & (bits < vocab_size))
        words = bits[row, col]
        m = sparse.csr_matrix(
            (np.ones(row.size, np.float32), (row, words)), shape=(bits.shape[0], vocab_size)
        )
        m.data[:] = 1.0  # a word seen twice is present once
        parts.append(m)
    if obs.real is not None:
        parts.append(np.asarray(obs.real, np.float32))
    return parts


def _inputs(parts, action: np.ndarray):
    """Percept parts and actions side by side (sparse when a part is sparse)."""
    from scipy import sparse

    if any(sparse.issparse(p) for p in parts):
        return sparse.hstack([*parts, action], format="csr", dtype=np.float32)
    return np.concatenate([*parts, action], axis=1)


def _repeat(parts, k: int):
    """Every percept row repeated ``k`` times (row ``i`` becomes rows ``i*k .. i*k+k-1``)."""
    from scipy import sparse

    out = []
    for p in parts:
        if sparse.issparse(p):
            out.append(p[np.repeat(np.arange(p.shape[0]), k)])
        else:
            out.append(np.repeat(p, k, axis=0))
    return out


def _max_over(regressor, parts, n: int, actions: np.ndarray, chunk: int = 200_000):
    """``(max_a Q(s_i, a), argmax)`` over the candidate ``actions`` for every percept row."""
    k = actions.shape[0]
    best = np.empty(n, np.float32)
    arg = np.empty(n, np.int64)
    rows = max(1, chunk // k)
    for start in range(0, n, rows):  # chunks of the database, bounded memory
        stop = min(n, start + rows)
        sub = [p[start:stop] for p in parts]
        x = _inputs(_repeat(sub, k), np.tile(actions, (stop - start, 1)))
        q = regressor.predict(x).reshape(stop - start, k)
        best[start:stop], arg[start:stop] = q.max(1), q.argmax(1)
    return best, arg


@dataclass
class ExtraTreesFQI:
    """The last iteration's regressor ``Q(s, a)`` and its greedy policy over ``actions``."""

    regressor: Any  # sklearn.ensemble.ExtraTreesRegressor, or FlatTrees (a loaded model)
    actions: np.ndarray  # float32[K, a]: the policy's candidate actions
    vocab_size: int
    real_dim: int
    has_bits: bool
    gamma: float
    history: list = field(default_factory=list)  # per iteration: dict(iteration, seconds, ...)

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def n_leaves(self) -> int:
        """Leaves of all the trees (the model's size)."""
        return _flat(self.regressor).n_leaves

    @property
    def nbytes(self) -> int:
        """Bytes of the trees' node arrays (feature, threshold, two children, value)."""
        return _flat(self.regressor).node_count * (4 + 8 + 8 + 8)

    def _parts(self, obs: Percepts):
        p = validate_percepts(obs, "obs")
        if self.has_bits and p.bits is None:
            raise ValueError("obs.bits is missing: the model was trained on visual words")
        if self.real_dim and (p.real is None or p.real.shape[1] != self.real_dim):
            raise ValueError(f"obs.real must have {self.real_dim} components")
        q = Percepts(bits=p.bits if self.has_bits else None,
                     real=p.real if self.real_dim else None)  # fmt: skip
        return percept_features(q, self.vocab_size), p.n

    def q(self, obs: Percepts, action: ArrayLike) -> np.ndarray:
        """``float32[n]`` Q(s, a)."""
        parts, n = self._parts(obs)
        action = _prep.query_action(action, n, self.action_dim)
        return self.regressor.predict(_inputs(parts, action)).astype(np.float32)

    def value(self, obs: Percepts) -> np.ndarray:
        """``float32[n]`` max over the candidate actions."""
        parts, n = self._parts(obs)
        return _max_over(self.regressor, parts, n, self.actions)[0]

    def act(self, obs: Percepts) -> np.ndarray:
        """``float32[n, a]`` the best candidate action."""
        parts, n = self._parts(obs)
        return self.actions[_max_over(self.regressor, parts, n, self.actions)[1]]

    def _callback(self, fn, shape_of):
        def host(bits, real):
            if self.has_bits:
                bits = np.asarray(bits)
                if bits.dtype == np.uint32:  # a word bitmap (words.word_bitmap, sense.words)
                    bits = bitmap_rows(bits)
            obs = Percepts(
                bits=bits if self.has_bits else None,
                real=None if not self.real_dim else np.asarray(real),
            )
            return np.asarray(fn(obs), np.float32)

        def pure(bits, real):
            n = (bits if self.has_bits else real).shape[0]
            out = jax.ShapeDtypeStruct(shape_of(n), jnp.float32)
            return jax.pure_callback(host, out, bits, real, vmap_method="sequential")

        return pure

    def value_fn(self) -> PerceptFn:
        """A jittable ``(bits, real) -> float32[n]`` (a host callback into scikit-learn)."""
        return self._callback(self.value, lambda n: (n,))

    def policy_fn(self) -> PerceptFn:
        """A jittable ``(bits, real) -> float32[n, a]`` (a host callback into scikit-learn)."""
        return self._callback(self.act, lambda n: (n, self.action_dim))

    def save(self, path: PathLike) -> None:
        """Write the trees' node arrays to ``path`` (``.npz``); ``rljc_jax.load`` reads them
        back as a :class:`FlatTrees` regressor that predicts the same values without
        scikit-learn."""
        flat = _flat(self.regressor)
        arrays = {f"trees_{k}": getattr(flat, k) for k in FlatTrees.FIELDS}
        arrays["actions"] = self.actions
        meta = {
            "format": ET_FORMAT,
            "version": 1,
            "vocab_size": self.vocab_size,
            "real_dim": self.real_dim,
            "has_bits": self.has_bits,
            "gamma": self.gamma,
            "depth": flat.depth,
            "history": [{k: v for k, v in h.items() if k != "seconds"} for h in self.history],
        }
        save_npz(path, arrays, meta)


@dataclass(frozen=True)
class FlatTrees:
    """An ensemble of regression trees as flat node arrays (every tree's nodes one after
    another; children ids global, ``-1`` at a leaf): the prediction of
    ``sklearn.ensemble.ExtraTreesRegressor`` (the mean of the trees' leaf values, a sample
    going left where ``x[feature] <= threshold``), in NumPy."""

    FIELDS = ("roots", "left", "right", "feature", "threshold", "value")
    roots: np.ndarray  # int64[E]: each tree's root node
    left: np.ndarray  # int64[N]
    right: np.ndarray  # int64[N]
    feature: np.ndarray  # int64[N]: the input column tested (-1 at a leaf)
    threshold: np.ndarray  # float64[N]
    value: np.ndarray  # float64[N]: a leaf's value
    depth: int  # the deepest tree's depth

    @classmethod
    def from_sklearn(cls, regressor) -> FlatTrees:
        trees = [e.tree_ for e in regressor.estimators_]
        offsets = np.cumsum([0] + [t.node_count for t in trees])

        def glob(child, off):
            return np.where(child >= 0, child + off, -1)

        pairs = list(zip(trees, offsets[:-1], strict=True))
        return cls(
            roots=offsets[:-1].astype(np.int64),
            left=np.concatenate([glob(t.children_left, o) for t, o in pairs]),
            right=np.concatenate([glob(t.children_right, o) for t, o in pairs]),
            feature=np.concatenate(
                [np.where(t.children_left >= 0, t.feature, -1) for t in trees]
            ).astype(np.int64),
            threshold=np.concatenate([t.threshold for t in trees]).astype(np.float64),
            value=np.concatenate([t.value.reshape(-1) for t in trees]).astype(np.float64),
            depth=int(max(t.max_depth for t in trees)),
        )

    @property
    def n_leaves(self) -> int:
        return int(np.sum(self.left < 0))

    @property
    def node_count(self) -> int:
        return int(self.left.shape[0])

    def predict(self, x, rows: int = 4096) -> np.ndarray:
        """``float64[n]``: the mean prediction of the trees for inputs ``x [n, d]`` (dense or
        sparse), walked level by level for blocks of ``rows`` samples."""
        n = x.shape[0]
        out = np.empty(n, np.float64)
        for start in range(0, n, rows):  # blocks of samples (bounded memory), not samples
            block = x[start : start + rows]
            block = np.asarray(block.toarray() if hasattr(block, "toarray") else block,
                               np.float32)  # fmt: skip
            sample = np.arange(block.shape[0])[None, :]
            node = np.repeat(self.roots[:, None], block.shape[0], axis=1)
            for _ in range(self.depth):
                f = self.feature[node]
                go_left = block[sample, np.maximum(f, 0)] <= self.threshold[node]
                step = np.where(go_left, self.left[node], self.right[node])
                node = np.where(f >= 0, step, node)
            total = np.zeros(block.shape[0], np.float64)
            for leaves in self.value[node]:  # the trees in order, as scikit-learn sums them
                total += leaves
            out[start : start + rows] = total / len(self.roots)
        return out


def _flat(regressor) -> FlatTrees:
    return regressor if isinstance(regressor, FlatTrees) else FlatTrees.from_sklearn(regressor)


ET_FORMAT = "rljc_jax.ExtraTreesFQI"


def _load(path) -> ExtraTreesFQI:
    arrays, meta = load_npz(path, ET_FORMAT)
    try:
        trees = FlatTrees(**{k: arrays[f"trees_{k}"] for k in FlatTrees.FIELDS},
                          depth=int(meta["depth"]))  # fmt: skip
        return ExtraTreesFQI(
            regressor=trees, actions=arrays["actions"], vocab_size=int(meta["vocab_size"]),
            real_dim=int(meta["real_dim"]), has_bits=bool(meta["has_bits"]),
            gamma=float(meta["gamma"]), history=list(meta["history"]),
        )  # fmt: skip
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: not a readable ExtraTreesFQI file (corrupt metadata)") from None


register_format(ET_FORMAT, _load)


def fit_extra_trees(
    data: Transitions,
    *,
    gamma: float = 0.9,
    iterations: int = 50,
    n_trees: int = 50,
    min_samples_split: int = 2,
    fqi_actions: int = 36,
    policy_actions: int = 72,
    action_low: ArrayLike | None = None,
    action_high: ArrayLike | None = None,
    seed: int = 0,
    n_jobs: int | None = -1,
    verbose: bool = False,
    callback: Callable[[dict], None] | None = None,
) -> ExtraTreesFQI:
    """FQI with Extra-Trees on ``data`` (module docstring); all inputs are candidate split
    features (``max_features=1.0``), as in Ernst et al.

    Args:
      data: the database, as for :func:`rljc_jax.fit` (float actions ``[n, a]``).
      gamma: the discount, in [0, 1).
      iterations: FQI iterations (each fits a new regressor on the previous one's targets).
      n_trees, min_samples_split: the regressor's settings.
      fqi_actions, policy_actions: candidate actions of the max in the targets and in the
        policy (:func:`candidate_actions`).
      action_low, action_high: the action box (default: the data's range).
      seed: the regressors' ``random_state`` (iteration ``k`` uses ``seed + k``) and the
        candidate samples.
      n_jobs: scikit-learn's parallelism (-1: every core).
      verbose: one progress line per iteration; callback: called with each iteration's dict.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    for name, v in (("iterations", iterations), ("n_trees", n_trees),
                    ("fqi_actions", fqi_actions), ("policy_actions", policy_actions)):  # fmt: skip
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"fit_extra_trees: {name} must be an int >= 1, got {v!r}")
    regressor_cls = _sklearn()
    host = validate_transitions(data)
    low, high = _prep.check_action_bounds(host.action, action_low, action_high)
    has_bits, real_dim = host.obs.bits is not None, 0
    if host.obs.real is not None:
        real_dim = int(host.obs.real.shape[1])
    vocab_size = 0
    if has_bits:
        vocab_size = 1 + int(max(host.obs.bits.max(initial=-1), host.next_obs.bits.max(initial=-1)))
    parts = percept_features(host.obs, vocab_size)
    next_parts = percept_features(host.next_obs, vocab_size)
    x = _inputs(parts, host.action)
    reward = host.reward.astype(np.float64)
    cont = gamma * (1.0 - host.done.astype(np.float64))
    fqi_a = candidate_actions(low, high, int(fqi_actions), seed)
    y, history, regressor = reward, [], None
    for k in range(int(iterations)):
        t0 = time.perf_counter()
        if regressor is not None:
            y = reward + cont * _max_over(regressor, next_parts, host.n, fqi_a)[0]
        regressor = regressor_cls(
            n_estimators=int(n_trees), min_samples_split=int(min_samples_split),
            max_features=1.0, random_state=int(seed) + k, n_jobs=n_jobs,
        )  # fmt: skip
        regressor.fit(x, y)
        stats = {"iteration": k, "target_mean": float(np.mean(y)),
                 "seconds": time.perf_counter() - t0}  # fmt: skip
        history.append(stats)
        if verbose:
            print(f"FQI+ET iter {k:3d} | mean target {stats['target_mean']:.4f} | "
                  f"{stats['seconds']:.2f} s", flush=True)  # fmt: skip
        if callback is not None:
            callback(stats)
    return ExtraTreesFQI(
        regressor=regressor,
        actions=candidate_actions(low, high, int(policy_actions), seed + 1),
        vocab_size=vocab_size,
        real_dim=real_dim,
        has_bits=has_bits,
        gamma=float(gamma),
        history=history,
    )
