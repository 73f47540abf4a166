"""The fitted models and their file format.

- :class:`RLJCModel`: a joint classifier J_k and its piecewise-constant Q function (Eq. 13);
  ``q``, ``value`` (Eq. 15), ``act``, and the pure ``value_fn`` / ``policy_fn`` for ``jit``.
- :class:`RLVCModel`: a perceptual classifier C_k and its Q table (Eq. 4).

File format: one ``.npz`` per model (``save`` / :func:`load`), written atomically
(:mod:`rljc_jax.io`). Arrays: the tree's nine ``tree_*`` fields (``tree.py``), the values, and
the model's own arrays; ``__meta__`` is a JSON string with the format name and version, the
config, the structure counters, the history less its timings and a SHA-256 checksum of every
array. The same model writes the same bytes (two fits of the same seed and data, the same
file): a loaded model's history has NaN ``seconds`` and empty ``stage_seconds``, which a run's
metrics hold instead. A file that is truncated, altered or of another kind is refused with a
one-line ``ValueError``; files of format version 1 (with the timings) are still read.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import asdict, dataclass, field

import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from . import _prep
from .io import checksum, read_npz, write_npz
from .qmodel import PerceptFn, QModel
from .tree import ACTION, BIT, REAL, JointTree, compatible_width, model_words, walk_stack
from .types import IterationStats, PathLike, Percepts, RLJCConfig
from .walks import assign_leaves, best_compatible

__all__ = [
    "RLJCModel",
    "RLVCModel",
    "TreeModel",
    "load",
    "register_format",
    "save_npz",
    "load_npz",
    "history_entry",
    "FORMAT_VERSION",
]

RLJC_FORMAT = "rljc_jax.RLJCModel"
RLVC_FORMAT = "rljc_jax.RLVCModel"
FORMAT_VERSION = 2  # 2: no timings in the history (1: with them; still read)
READ_VERSIONS = (1, 2)
TIMING_FIELDS = ("seconds", "stage_seconds")
"""History fields that are wall-clock timings: kept in memory, never written (they would make
two fits of the same seed and data write different files; a run's metrics hold them)."""
_LOADERS: dict = {}  # other model formats (the forest's), registered by their modules
_HOMES = {"rljc_jax.NeuralQ": "rljc_jax.baselines.neural",
          "rljc_jax.ExtraTreesFQI": "rljc_jax.baselines.extra_trees"}  # fmt: skip
"""The modules that register the baselines' formats, imported when a file of one is loaded."""


def register_format(name: str, loader) -> None:
    """Let :func:`load` read files of format ``name`` with ``loader(path)``."""
    _LOADERS[name] = loader


class TreeModel:
    """Structure counts shared by the RLJC and RLVC models (both hold a ``tree``)."""

    # the fields both subclasses (dataclasses) define
    tree: JointTree
    values: np.ndarray
    config: RLJCConfig
    vocab_size: int
    real_dim: int
    has_bits: bool
    complete: bool
    history: list

    @property
    def n_leaves(self) -> int:
        return self.tree.n_leaves

    @property
    def n_percept_tests(self) -> int:
        return self.tree.n_tests((BIT, REAL))

    @property
    def n_action_tests(self) -> int:
        return self.tree.n_tests((ACTION,))

    @property
    def nbytes(self) -> int:
        """Bytes of the live part of the model: 24 per node (kind, index, threshold, two
        children, leaf id), per leaf its node, action box and values (the forest's count)."""
        box = 2 * int(np.asarray(self.tree.full_low).reshape(-1).shape[0])
        per_value = int(np.prod(np.shape(self.values)[1:], dtype=np.int64))
        per_leaf = 4 * (1 + box + per_value)
        return int(self.tree.n_nodes * 24 + self.tree.n_leaves * per_leaf)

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
            "history": [history_entry(h) for h in self.history],
            **meta,
        }
        save_npz(path, arrays, meta)


def _read(path, fmt: str, full_low=None, full_high=None):
    """``(arrays, tree, common model fields)`` of a file written by ``TreeModel._write``."""
    arrays, meta = load_npz(path, fmt)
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

    def leaves(self, obs: Percepts, action: ArrayLike) -> np.ndarray:
        """Joint class J(s, a) of each pair, ``int32[n]``."""
        bits, real, n = self._percepts(obs)
        action = _prep.query_action(action, n, self.action_dim)
        return np.asarray(assign_leaves(self.tree.as_arrays(), bits, real, jnp.asarray(action)))

    def q(self, obs: Percepts, action: ArrayLike) -> np.ndarray:
        """Q(s, a) = r[J(s, a)], ``float32[n]`` (Eq. 13)."""
        return self.values[self.leaves(obs, action)]

    def value(self, obs: Percepts) -> np.ndarray:
        """V(s) = max over the compatible classes of r (Eq. 15), ``float32[n]``."""
        bits, real, _ = self._percepts(obs)
        return np.asarray(self.value_fn()(bits, real))

    def act(self, obs: Percepts) -> np.ndarray:
        """Greedy action ``float32[n, a]``: centre of the best compatible class's action box."""
        bits, real, _ = self._percepts(obs)
        return np.asarray(self.policy_fn()(bits, real))

    def best_leaf(self, obs: Percepts) -> np.ndarray:
        """The compatible class that attains V(s) (ties: lowest id), ``int32[n]``."""
        bits, real, _ = self._percepts(obs)
        ta = self.tree.as_arrays()
        _, leaf = best_compatible(ta, jnp.asarray(self.values), bits, real, self._stack())
        return np.asarray(leaf)

    def _stack(self) -> int:
        """The walks' stack: the tree's depth or its compatible-width bound, the smaller."""
        t = self.tree
        width = compatible_width(t.kind, t.true_child, t.false_child, t.n_nodes)
        return walk_stack(t.depth(), width)

    def _words(self, bits):
        """The walks' form of the percepts' words: a bitmap over the model's vocabulary
        (``words.word_bitmap``; traceable)."""
        if bits is None or not self.has_bits or bits.shape[-1] == 0:
            return bits
        return model_words(bits, self.vocab_size, self.tree.kind, self.tree.index)

    def _greedy(self):
        ta = self.tree.as_arrays()
        values = jnp.asarray(self.values)
        cap = self._stack()
        centre = jnp.asarray(
            np.clip(
                0.5 * (self.tree.action_low + self.tree.action_high),
                self.action_low,
                self.action_high,
            )
        )
        return ta, values, cap, centre

    def value_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> float32[n]`` computing Eq. (15)."""
        ta, values, cap, _ = self._greedy()

        def value(bits, real):
            return best_compatible(ta, values, self._words(bits), real, cap)[0]

        return value

    def policy_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> float32[n, a]`` greedy policy (Eq. 15).

        Compose it with a sensor inside ``jit``/``lax.scan``: the tree is closed over as
        constants.
        """
        ta, values, cap, centre = self._greedy()

        def policy(bits, real):
            _, leaf = best_compatible(ta, values, self._words(bits), real, cap)
            return centre[leaf]

        return policy

    # --------------------------------------------------------------- persistence
    def save(self, path: PathLike) -> None:
        """Write the model to ``path`` (``.npz``; exact round trip with :func:`load`)."""
        self._write(
            path,
            RLJC_FORMAT,
            {
                "values": self.values,
                "action_low": self.action_low,
                "action_high": self.action_high,
                "full_low": self.tree.full_low,
                "full_high": self.tree.full_high,
            },
            {},
        )


def history_entry(stats) -> dict:
    """A history entry (``IterationStats``, ``ForestStats``) as the file holds it: its fields
    less the timings (:data:`TIMING_FIELDS`)."""
    return {k: v for k, v in asdict(stats).items() if k not in TIMING_FIELDS}


def save_npz(path, arrays: dict, meta: dict) -> None:
    """Write a model file: ``arrays`` and ``meta`` (JSON, with the arrays' checksum added) as
    an ``.npz``, atomically and byte for byte the same for the same content
    (:func:`rljc_jax.io.write_npz`)."""
    meta = {**meta, "checksum": checksum(arrays)}
    write_npz(path, __meta__=np.array(json.dumps(meta)), **arrays)


def load_npz(path, expected_format: str | None):
    """``(arrays, meta)`` of a model file of ``expected_format`` (None: any known format).

    Raises a one-line ``ValueError`` naming ``path`` for a file that is not a readable model
    file, of another format or version, or corrupt (checksum); ``FileNotFoundError`` where
    there is no file.
    """
    arrays = read_npz(path, "rljc_jax model file")
    if "__meta__" not in arrays:
        raise ValueError(f"{path}: not an rljc_jax model file (no metadata)")
    try:
        meta = json.loads(str(arrays.pop("__meta__")))
    except (json.JSONDecodeError, UnicodeError):
        raise ValueError(f"{path}: not a readable rljc_jax model file (corrupt metadata)") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: not a readable rljc_jax model file (corrupt metadata)")
    if expected_format is None and meta.get("format") in _HOMES:
        importlib.import_module(_HOMES[meta["format"]])  # registers its loader
    known = (RLJC_FORMAT, RLVC_FORMAT, *_LOADERS) if expected_format is None else (expected_format,)
    if meta.get("format") not in known:
        raise ValueError(
            f"{path}: expected a {' or '.join(known)} file, found {meta.get('format')!r}"
        )
    if meta.get("version") not in READ_VERSIONS:
        raise ValueError(f"{path}: unsupported format version {meta.get('version')}")
    if checksum(arrays) != meta.get("checksum"):
        raise ValueError(f"{path}: checksum mismatch, the file is corrupt")
    return arrays, meta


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

    def classes(self, obs: Percepts) -> np.ndarray:
        bits, real, _ = _prep.query_percepts(obs, self.has_bits, self.real_dim)
        return np.asarray(assign_leaves(self.tree.as_arrays(), bits, real, None))

    def q(self, obs: Percepts, action: ArrayLike) -> np.ndarray:
        action = np.asarray(action)
        if action.dtype.kind not in "iu":
            raise TypeError(f"action must be integer action ids, got {action.dtype}")
        return self.values[self.classes(obs), action.astype(np.int64)]

    def value(self, obs: Percepts) -> np.ndarray:
        return np.asarray(
            self.value_fn()(*_prep.query_percepts(obs, self.has_bits, self.real_dim)[:2])
        )

    def act(self, obs: Percepts) -> np.ndarray:
        """Greedy action ids ``int32[n]`` (ties: lowest id; cells without data never win)."""
        return np.asarray(
            self.policy_fn()(*_prep.query_percepts(obs, self.has_bits, self.real_dim)[:2])
        )

    def _masked(self):
        return jnp.asarray(np.where(self.counts > 0, self.values, -np.inf).astype(np.float32))

    def value_fn(self) -> PerceptFn:
        ta, q = self.tree.as_arrays(), self._masked()

        def value(bits, real):
            v = jnp.max(q[assign_leaves(ta, bits, real, None)], axis=1)
            return jnp.where(jnp.isfinite(v), v, 0.0)

        return value

    def policy_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> int32[n]`` greedy policy."""
        ta, q = self.tree.as_arrays(), self._masked()

        def policy(bits, real):
            return jnp.argmax(q[assign_leaves(ta, bits, real, None)], axis=1).astype(jnp.int32)

        return policy

    def save(self, path: PathLike) -> None:
        self._write(
            path,
            RLVC_FORMAT,
            {"values": self.values, "counts": self.counts},
            {"n_actions": self.n_actions},
        )


def load(path: PathLike) -> QModel:
    """Read a model file written by the ``save`` of any :class:`rljc_jax.QModel`: an
    ``RLJCModel``, ``RLVCModel``, ``RLJCForest`` or a baseline's model."""
    _, meta = load_npz(path, None)
    if meta["format"] in _LOADERS:
        return _LOADERS[meta["format"]](path)
    if meta["format"] == RLVC_FORMAT:
        empty = np.zeros((0,), np.float32)
        arrays, meta, common = _read(path, RLVC_FORMAT, full_low=empty, full_high=empty)
        return RLVCModel(
            values=arrays["values"],
            counts=arrays["counts"],
            n_actions=int(meta["n_actions"]),
            **common,
        )
    arrays, _, common = _read(path, RLJC_FORMAT)
    return RLJCModel(
        values=arrays["values"],
        action_low=arrays["action_low"],
        action_high=arrays["action_high"],
        **common,
    )
