"""The fitted forest of joint trees (:func:`rljc_jax.fit_forest`) and its file format.

:class:`RLJCForest` has the interface of :class:`~rljc_jax.models.RLJCModel`: ``q``,
``value``, ``act``, the pure ``value_fn`` / ``policy_fn`` for ``jit``, ``save`` and
:func:`rljc_jax.load`. Its arrays are the stacked trees (``tree_*``, leading axis ``T``) and
the values ``float32[T, C // 2]``, written like the single-tree models (atomic ``.npz`` with a
checksum, the same bytes for the same forest, no timings; :mod:`rljc_jax.models`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from . import _prep
from .forest import compatible_width, forest_max, forest_q, line_width
from .models import FORMAT_VERSION, history_entry, load_npz, register_format, save_npz
from .qmodel import PerceptFn
from .tree import ACTION, BIT, REAL, JointTree, TreeArrays, model_words, stack_capacity
from .types import PathLike, Percepts, RLJCConfig

__all__ = ["RLJCForest", "ForestStats", "FOREST_FORMAT"]

FOREST_FORMAT = "rljc_jax.RLJCForest"


@dataclass
class ForestStats:
    """One FQI iteration of :func:`rljc_jax.fit_forest`."""

    iteration: int
    mean_leaves: float  # leaves per tree
    rounds: int  # split rounds of the growth (the trees' depth); 0: kept, not re-grown
    residual_variance: float  # mean within-leaf variance of the targets
    value_change: float  # max |V_k - V_{k-1}| at the next percepts (NaN at k = 0; per-tree
    # targets: over every tree's own V; warm-started: against the warm model's V)
    seconds: float = field(default=math.nan, compare=False)  # wall clock: not saved (NaN loaded)


@dataclass
class RLJCForest:
    """``T`` joint classifiers J_b with their values: ``Q(s, a) = mean_b r_b[J_b(s, a)]``."""

    arrays: dict  # the nine JointTree fields, each stacked: int32[T, C], ..., float32[T, C/2, a]
    values: np.ndarray  # float32[T, C // 2]
    n_nodes: np.ndarray  # int32[T]
    tree_leaves: np.ndarray  # int32[T], leaves of each tree
    config: RLJCConfig
    action_low: np.ndarray  # float32[a]
    action_high: np.ndarray
    vocab_size: int
    real_dim: int
    has_bits: bool
    history: list = field(default_factory=list)  # ForestStats per FQI iteration (bagged: tree)
    n_samples: int = 0
    bootstrap: bool = True
    complete: bool = True
    honest: bool = False  # grown honestly (``fit_forest(honest=True)``)
    cuts: str = "best"  # the threshold candidates (``fit_forest(cuts=...)``)
    growth: str = "regrown"  # "regrown": fit_forest; "fixed-point": fit_bagged's rj.fit trees
    targets: str = "joint"  # FQI targets from the forest's max, or each tree's own ("per-tree")
    self_loops: str = "bootstrap"  # s' = s valued r + gamma V(s) ("bootstrap") or r / (1 - gamma)
    action_columns: tuple | None = None  # the components the trees could test (None: all)

    @classmethod
    def from_device(cls, trees: TreeArrays, values, n_nodes, n_leaves, **fields) -> RLJCForest:
        arrays = {k: np.asarray(getattr(trees, k)) for k in JointTree.ARRAY_FIELDS}
        return cls(
            arrays=arrays,
            values=np.asarray(values, np.float32),
            n_nodes=np.asarray(n_nodes, np.int32),
            tree_leaves=np.asarray(n_leaves, np.int32),
            **fields,
        )

    # --------------------------------------------------------------- structure
    @property
    def n_trees(self) -> int:
        return int(self.values.shape[0])

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def n_leaves(self) -> int:
        """Joint classes of the whole forest (the model's size in leaves)."""
        return int(self.tree_leaves.sum())

    def _count(self, kinds) -> int:
        kind = self.arrays["kind"]
        live = np.arange(kind.shape[1])[None, :] < self.n_nodes[:, None]
        return int((np.isin(kind, list(kinds)) & live).sum())

    @property
    def n_percept_tests(self) -> int:
        return self._count((BIT, REAL))

    @property
    def n_action_tests(self) -> int:
        return self._count((ACTION,))

    @property
    def nbytes(self) -> int:
        """Bytes of the live part of the arrays (nodes and leaves in use)."""
        per_node = 4 * 6  # kind, index, threshold, two children, leaf id
        per_leaf = 4 * (1 + 2 * self.action_dim) + 4  # node_of_leaf, action box, value
        return int(self.n_nodes.sum() * per_node + self.tree_leaves.sum() * per_leaf)

    def tree(self, b: int) -> JointTree:
        """Tree ``b`` as a host :class:`JointTree` (for inspection)."""
        return JointTree(
            **{k: self.arrays[k][b].copy() for k in JointTree.ARRAY_FIELDS},
            full_low=self.action_low.copy(),
            full_high=self.action_high.copy(),
            n_nodes=int(self.n_nodes[b]),
            n_leaves=int(self.tree_leaves[b]),
        )

    def _static(self):
        """Device arrays and the static sizes of the walks (cached)."""
        if getattr(self, "_cache", None) is None:
            trees = TreeArrays(*(jnp.asarray(self.arrays[k]) for k in JointTree.ARRAY_FIELDS))
            depth = max(self.tree(b).depth() for b in range(self.n_trees))
            width = max(
                compatible_width(self.arrays["kind"][b], self.arrays["true_child"][b],
                                 self.arrays["false_child"][b], int(self.n_nodes[b]))
                for b in range(self.n_trees)
            )  # fmt: skip
            a = self.action_dim
            self._cache = (
                trees,
                jnp.asarray(self.values),
                stack_capacity(depth),
                max(1, width),
                jnp.asarray(self.action_low),
                jnp.asarray(self.action_high),
                line_width(trees, a, depth + 1) if a > 1 else None,
            )
        return self._cache

    def _words(self, bits):
        """The walks' form of the percepts' words: a bitmap over the model's vocabulary
        (``words.word_bitmap``; traceable)."""
        if bits is None or not self.has_bits or bits.shape[-1] == 0:
            return bits
        return model_words(bits, self.vocab_size, self.arrays["kind"], self.arrays["index"])

    # --------------------------------------------------------------- queries
    def _percepts(self, obs, name="obs"):
        return _prep.query_percepts(obs, self.has_bits, self.real_dim, name)

    def q(self, obs: Percepts, action: ArrayLike) -> np.ndarray:
        """Q(s, a) = mean over the trees of r_b[J_b(s, a)], ``float32[n]``."""
        bits, real, n = self._percepts(obs)
        action = _prep.query_action(action, n, self.action_dim)
        trees, values, *_ = self._static()
        return np.asarray(forest_q(trees, values, bits, real, jnp.asarray(action)))

    def value(self, obs: Percepts) -> np.ndarray:
        """V(s) = max over the action of Q(s, a), ``float32[n]`` (exact for one component)."""
        bits, real, _ = self._percepts(obs)
        return np.asarray(self.value_fn()(bits, real))

    def act(self, obs: Percepts) -> np.ndarray:
        """Greedy action ``float32[n, a]``: the centre of the best cell (one component) or the
        best candidate box centre (several)."""
        bits, real, _ = self._percepts(obs)
        return np.asarray(self.policy_fn()(bits, real))

    def value_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> float32[n]``."""
        trees, values, cap, width, low, high, line = self._static()

        def value(bits, real):
            return forest_max(
                trees, values, self._words(bits), real, low, high, stack_cap=cap, width=width,
                line=line,
            )[0]  # fmt: skip

        return value

    def policy_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> float32[n, a]`` greedy policy."""
        trees, values, cap, width, low, high, line = self._static()

        def policy(bits, real):
            return forest_max(
                trees, values, self._words(bits), real, low, high, stack_cap=cap, width=width,
                line=line,
            )[1]  # fmt: skip

        return policy

    # --------------------------------------------------------------- persistence
    def save(self, path: PathLike) -> None:
        """Write the forest to ``path`` (``.npz``; exact round trip with ``rljc_jax.load``)."""
        arrays = {
            **{f"tree_{k}": v for k, v in self.arrays.items()},
            "values": self.values,
            "n_nodes": self.n_nodes,
            "tree_leaves": self.tree_leaves,
            "action_low": self.action_low,
            "action_high": self.action_high,
        }
        meta = {
            "format": FOREST_FORMAT,
            "version": FORMAT_VERSION,
            "config": asdict(self.config),
            "vocab_size": self.vocab_size,
            "real_dim": self.real_dim,
            "has_bits": self.has_bits,
            "history": [history_entry(h) for h in self.history],
            "n_samples": self.n_samples,
            "bootstrap": self.bootstrap,
            "complete": self.complete,
            "honest": self.honest,
            "cuts": self.cuts,
            "growth": self.growth,
            "targets": self.targets,
            "self_loops": self.self_loops,
            "action_columns": None if self.action_columns is None else list(self.action_columns),
        }
        save_npz(path, arrays, meta)


def _load(path) -> RLJCForest:
    arrays, meta = load_npz(path, FOREST_FORMAT)
    known_values = {"targets": ("joint", "per-tree"), "self_loops": ("bootstrap", "stay", "repeat")}
    for key, known in known_values.items():
        if meta.get(key, known[0]) not in known:
            raise ValueError(f"{path}: corrupt metadata ({key} {meta[key]!r} is not one of "
                             f"{known})")  # fmt: skip
    return RLJCForest(
        arrays={k: arrays[f"tree_{k}"] for k in JointTree.ARRAY_FIELDS},
        values=arrays["values"],
        n_nodes=arrays["n_nodes"],
        tree_leaves=arrays["tree_leaves"],
        config=RLJCConfig(**meta["config"]),
        action_low=arrays["action_low"],
        action_high=arrays["action_high"],
        vocab_size=int(meta["vocab_size"]),
        real_dim=int(meta["real_dim"]),
        has_bits=bool(meta["has_bits"]),
        history=[ForestStats(**h) for h in meta["history"]],
        n_samples=int(meta["n_samples"]),
        bootstrap=bool(meta["bootstrap"]),
        complete=bool(meta["complete"]),
        honest=bool(meta.get("honest", False)),  # files written before the option: False
        cuts=str(meta.get("cuts", "best")),
        growth=str(meta.get("growth", "regrown")),  # files written before fit_bagged: regrown
        targets=str(meta.get("targets", "joint")),  # files written before the option: joint
        self_loops=str(meta.get("self_loops", "bootstrap")),
        action_columns=(
            None
            if meta.get("action_columns") is None
            else tuple(int(c) for c in meta["action_columns"])
        ),  # fmt: skip
    )


register_format(FOREST_FORMAT, _load)
