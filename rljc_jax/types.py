"""Data model: percepts, transitions and the RLJC configuration.

Shapes (documented once, here):

- ``Percepts.bits: int32[n, k]``  ids of the binary perceptual features (visual words) present in
  each percept, in ``[0, 2**31 - 1)``; ``-1`` is padding. Ids need not be sorted; duplicates in
  a row are harmless. Any integer dtype is accepted; ids outside that range are refused, never
  wrapped.
- ``Percepts.real: float32[n, d]`` continuous percept components.
- ``Transitions.action: float32[n, a]`` (RLJC) or ``int32[n]`` (RLVC, discrete action index).
- ``Transitions.reward: float32[n]``, ``Transitions.done: bool[n]`` (terminal: no bootstrap).

Either ``bits`` or ``real`` may be absent (``None``), not both. Both classes are registered as
JAX pytrees, so they pass through ``jit`` and ``vmap`` unchanged.

Fields may be NumPy or JAX arrays. ``fit`` and ``fit_rlvc`` validate a host copy, then place the
canonical arrays where a ``jax.Array`` field already was: a database sharded over devices on the
sample axis (``jax.device_put(x, NamedSharding(mesh, PartitionSpec('data')))``) is fitted with
partitioned kernels (``docs/design.md`` §8, ``tests/test_sharding.py``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

__all__ = [
    "Percepts",
    "Transitions",
    "RLJCConfig",
    "IterationStats",
    "validate_percepts",
    "validate_transitions",
]


PathLike = str | os.PathLike
"""A file path, as ``open`` takes it."""


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Percepts:
    """A batch of percepts: visual-word ids (``bits``) and/or real components (``real``)."""

    bits: Any = None  # int32[n, k], -1 = padding
    real: Any = None  # float32[n, d]

    def __post_init__(self):
        if self.bits is None and self.real is None:
            raise ValueError("Percepts: at least one of `bits` or `real` must be given")

    @property
    def n(self) -> int:
        arr = self.bits if self.bits is not None else self.real
        return int(arr.shape[0])

    def take(self, idx: np.ndarray | list[int] | slice) -> Percepts:
        """Rows ``idx`` of every field (host-side helper)."""
        return Percepts(
            bits=None if self.bits is None else self.bits[idx],
            real=None if self.real is None else self.real[idx],
        )


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Transitions:
    """A database of interactions ``<s_t, a_t, r_{t+1}, s_{t+1}>`` (paper section 2.1)."""

    obs: Percepts
    action: Any  # float32[n, a] (RLJC) or int32[n] (RLVC)
    reward: Any  # float32[n]
    next_obs: Percepts
    done: Any  # bool[n]

    @property
    def n(self) -> int:
        return int(np.shape(self.reward)[0])

    def take(self, idx: np.ndarray | list[int] | slice) -> Transitions:
        """Interactions ``idx`` (host-side helper: a bootstrap, a subset)."""
        return Transitions(
            obs=self.obs.take(idx), action=np.asarray(self.action)[idx],
            reward=np.asarray(self.reward)[idx], next_obs=self.next_obs.take(idx),
            done=np.asarray(self.done)[idx],
        )  # fmt: skip


@dataclass(frozen=True)
class RLJCConfig:
    """Hyper-parameters of RLJC and RLVC. Every field is validated at construction."""

    gamma: float = 0.9
    """Discount factor, in [0, 1)."""
    tau: float = 1e-6
    """Variance threshold above which a leaf's Bellman residuals mark it aliased (paper tau)."""
    alpha: float = 0.05
    """Significance level of the two-sample Student's t-test that accepts a split."""
    bonferroni: bool = True
    """Divide ``alpha`` by the number of candidate splits a leaf had."""
    min_leaf_size: int = 10
    """Minimum number of interactions on each side of a split."""
    max_iterations: int = 200
    """Maximum number of outer iterations J_0, J_1, ... (each splits every aliased leaf it can)."""
    max_leaves: int = 4096
    """Growth stops before the tree would exceed this many leaves."""
    fqi_tol: float = 1e-6
    """FQI stops when max |r_{i+1} - r_i| < fqi_tol * max(1, max |reward|)."""
    fqi_max_iter: int = 2000
    """Maximum number of Fitted Q Iteration sweeps per outer iteration."""
    seed: int = 0
    """Seed of every random choice of a fit. A single tree makes one: the hash weights of the
    compatible-set grouping (the groups are exact whatever they are; only the order of FQI's
    float sums follows them). ``fit`` is deterministic given the data and the seed."""
    percept_splits: bool = True
    """Allow tests on perceptual features (BIT and REAL)."""
    action_splits: bool = True
    """Allow tests on action components (RLJC only)."""
    action_alpha: float | None = None
    """A stricter gate for action tests: when set, a leaf's best split, if it tests an action
    component, is accepted only if its p-value is also below ``action_alpha / m`` (``m`` the
    leaf's candidate splits: Bonferroni, whatever ``bonferroni`` says); where it is not, the
    leaf takes its best percept test instead, under ``alpha``'s gate. Percept tests keep
    ``alpha``'s gate. None: one gate for both. It keeps loose gates (a forest's) from testing
    components that change nothing (``docs/design.md`` §10)."""

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"RLJCConfig.{name}: {why} (got {getattr(self, name)!r})")

        for name in ("gamma", "tau", "alpha", "fqi_tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TypeError(f"RLJCConfig.{name} must be a real number, got {type(v).__name__}")
            if not math.isfinite(float(v)):
                bad(name, "must be finite")
        if not 0.0 <= self.gamma < 1.0:
            bad("gamma", "must lie in [0, 1)")
        if self.tau < 0:
            bad("tau", "must be >= 0")
        if not 0.0 < self.alpha < 1.0:
            bad("alpha", "must lie in (0, 1)")
        if self.action_alpha is not None:
            v = self.action_alpha
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TypeError("RLJCConfig.action_alpha must be a real number or None, got "
                                f"{type(v).__name__}")  # fmt: skip
            if not 0.0 < float(v) < 1.0:
                bad("action_alpha", "must lie in (0, 1) or be None")
        if self.fqi_tol <= 0:
            bad("fqi_tol", "must be > 0")
        for name in ("min_leaf_size", "max_iterations", "max_leaves", "fqi_max_iter", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise TypeError(f"RLJCConfig.{name} must be an int, got {type(v).__name__}")
        if self.min_leaf_size < 1:
            bad("min_leaf_size", "must be >= 1")
        if self.max_iterations < 0:
            bad("max_iterations", "must be >= 0")
        if self.max_leaves < 1:
            bad("max_leaves", "must be >= 1")
        if self.fqi_max_iter < 1:
            bad("fqi_max_iter", "must be >= 1")
        for name in ("bonferroni", "percept_splits", "action_splits"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"RLJCConfig.{name} must be a bool")

    def replace(self, **changes: Any) -> RLJCConfig:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class IterationStats:
    """What one outer iteration did (one entry of a model's ``history``)."""

    iteration: int
    n_leaves: int  # classes of J_k (joint classes for RLJC, perceptual classes for RLVC)
    n_aliased: int  # classes with residual variance above tau (RLVC: for some action)
    splits_percept: int  # splits made on BIT / REAL features
    splits_action: int  # splits made on ACTION features
    fqi_iterations: int
    fqi_delta: float  # last max |r_{i+1} - r_i|
    residual_variance: float  # pooled within-segment variance of the residuals
    n_groups: int  # distinct compatible sets among the next percepts
    # wall-clock timings: not part of the model (ignored by ==, not saved; NaN when loaded)
    seconds: float = field(default=math.nan, compare=False)
    stage_seconds: dict = field(default_factory=dict, compare=False)  # step, grow, assign


INT32_MIN, INT32_MAX = int(np.iinfo(np.int32).min), int(np.iinfo(np.int32).max)
MAX_WORD_ID = INT32_MAX - 1
"""The largest word id: ``int32``'s largest value is the canonical rows' padding key
(``tree.PAD_KEY``), and a vocabulary of ``1 + id`` words must be an ``int32`` too."""


def _as_array(x, name: str, kind: str, ndim: int) -> np.ndarray:
    """Host copy of ``x`` with a dtype of ``kind`` ('i', 'f', 'b') and rank ``ndim``."""
    if x is None:
        raise TypeError(f"{name} is missing")
    arr = np.asarray(x)
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have rank {ndim}, got shape {arr.shape}")
    if kind == "i":
        if arr.dtype.kind not in "iu":
            raise TypeError(f"{name} must have an integer dtype, got {arr.dtype}")
        if arr.dtype.itemsize >= 4 and arr.dtype != np.int32 and arr.size:  # refused, not wrapped
            low, high = int(arr.min()), int(arr.max())
            if low < INT32_MIN or high > INT32_MAX:
                bad = low if low < INT32_MIN else high
                raise ValueError(f"{name}: {bad} does not fit in int32")
        return arr.astype(np.int32)
    if kind == "f":
        if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
            raise TypeError(f"{name} must have a real dtype, got {arr.dtype}")
        arr = arr.astype(np.float32)
        if not np.all(np.isfinite(arr)):
            bad = int(np.argmax(~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1)))
            raise ValueError(f"{name} contains NaN or inf (first at row {bad})")
        return arr
    if kind == "b":
        if arr.dtype != np.bool_:
            raise TypeError(f"{name} must have dtype bool, got {arr.dtype}")
        return arr
    raise AssertionError(kind)


def _word_ids(x, name: str) -> np.ndarray:
    """``int32`` word ids in ``[0, MAX_WORD_ID]`` and padding ``-1``; others refused before the
    cast (an ``int64`` id past ``int32`` would wrap: ``2**32 - 1`` to the padding)."""
    arr = np.asarray(x)
    if arr.dtype.kind in "iu" and arr.ndim == 2 and arr.size:
        low, high = int(arr.min()), int(arr.max())
        if low < -1:
            raise ValueError(f"{name}: ids must be >= -1 (-1 is padding), found {low}")
        if high > MAX_WORD_ID:
            raise ValueError(f"{name}: ids must be <= {MAX_WORD_ID}, found {high}")
    return _as_array(arr, name, "i", 2)


def validate_percepts(p: Percepts, name: str = "obs", n: int | None = None) -> Percepts:
    """Check a ``Percepts`` batch and return a host (NumPy) copy with canonical dtypes."""
    if not isinstance(p, Percepts):
        raise TypeError(f"{name} must be a Percepts, got {type(p).__name__}")
    bits = real = None
    if p.bits is not None:
        bits = _word_ids(p.bits, f"{name}.bits")
    if p.real is not None:
        real = _as_array(p.real, f"{name}.real", "f", 2)
    rows = {a.shape[0] for a in (bits, real) if a is not None}
    if len(rows) != 1:
        raise ValueError(f"{name}.bits and {name}.real have different lengths {sorted(rows)}")
    (m,) = rows
    if n is not None and m != n:
        raise ValueError(f"{name} has {m} rows, expected {n}")
    return Percepts(bits=bits, real=real)


def validate_transitions(data: Transitions, discrete: bool = False) -> Transitions:
    """Check a database of interactions; return a host copy with canonical dtypes.

    Raises ``ValueError``/``TypeError`` naming the offending field.
    """
    if not isinstance(data, Transitions):
        raise TypeError(f"data must be a Transitions, got {type(data).__name__}")
    reward = _as_array(data.reward, "reward", "f", 1)
    n = reward.shape[0]
    if n == 0:
        raise ValueError("data is empty: reward has length 0")
    if discrete:
        action = _as_array(data.action, "action", "i", 1)
    else:
        action = _as_array(data.action, "action", "f", 2)
        if action.shape[1] == 0:
            raise ValueError("action must have at least one component, got shape (n, 0)")
    if action.shape[0] != n:
        raise ValueError(f"action has {action.shape[0]} rows, reward has {n}")
    done = _as_array(data.done, "done", "b", 1)
    if done.shape[0] != n:
        raise ValueError(f"done has {done.shape[0]} rows, reward has {n}")
    obs = validate_percepts(data.obs, "obs", n)
    next_obs = validate_percepts(data.next_obs, "next_obs", n)
    for f in ("bits", "real"):
        a, b = getattr(obs, f), getattr(next_obs, f)
        if (a is None) != (b is None):
            raise ValueError(f"obs.{f} and next_obs.{f}: one is given and the other is not")
        if f == "real" and a is not None and a.shape[1] != b.shape[1]:
            raise ValueError(f"obs.real has {a.shape[1]} components, next_obs.real {b.shape[1]}")
    return Transitions(obs=obs, action=action, reward=reward, next_obs=next_obs, done=done)
