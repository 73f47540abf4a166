"""``fit_bagged``: a forest of the paper's own joint trees, each grown by :func:`rljc_jax.fit` on
a bootstrap of the database to its own FQI fixed point; ``Q(s, a) = mean_b Q_b(s, a)``.

The other forest learner, :func:`rljc_jax.fit_forest`, runs one FQI over the whole forest and
re-grows every tree from the root on the current targets. With visual percepts that re-growth is
what costs the value map (``docs/studies/forests.md``, where the visual forest's value error
comes from: with the paper's gate, one re-grown tree has value correlation 0.84 where
``rj.fit``'s tree has 0.94; ten bagged ``rj.fit`` trees 0.90 where ten re-grown ones have
0.85), while averaging lifts the score in both. Bagging
keeps each tree's criterion the paper's: a class is split where the Bellman residuals of its
own fixed point vary.

Each fit is the paper's host-driven outer loop, not a ``vmap``-able program: the first tree is
fitted alone (it compiles the kernels; every tree learns from rows of the one prepared database,
so all share its shapes), the others ``workers`` at a time (default 1); then they are stacked
into an :class:`~rljc_jax.forest_model.RLJCForest` of one capacity, whose queries are the
forest's ``vmap``-ped kernels.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np
from numpy.typing import ArrayLike

from . import _prep
from .forest_fit import CHOICES, FOREST_CONFIG, SelfLoops, tree_samples
from .forest_model import ForestStats, RLJCForest
from .rljc import fit_prepared
from .tree import JointTree
from .types import RLJCConfig, Transitions

__all__ = ["BAGGED_CONFIG", "fit_bagged"]

BAGGED_CONFIG = FOREST_CONFIG.replace(min_leaf_size=5)
"""The default gate of the bagged trees: the forest's (alpha 0.5, no Bonferroni) with classes
of at least 5 (leaves of 2 cost the value map: ``docs/studies/forests.md``, where the visual
forest's value error comes from)."""


def _check_workers(workers) -> int:
    if workers is None:
        return 1
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"fit_bagged: workers must be an int >= 1, got {workers!r}")
    return int(workers)


def _subsamples(key, n_trees: int, n: int, fraction) -> np.ndarray:
    """``int[T, m]``: per tree ``m = round(fraction * n)`` distinct interactions, ascending."""
    m = max(1, int(round(float(fraction) * n)))
    keys = jax.random.split(key, n_trees)
    perm = np.asarray(jax.vmap(lambda k: jax.random.permutation(k, n))(keys))
    return np.sort(perm[:, :m], axis=1)


def fit_bagged(
    data: Transitions,
    config: RLJCConfig | None = None,
    n_trees: int = 10,
    *,
    bootstrap: bool = True,
    subsample: float | None = None,
    action_low: ArrayLike | None = None,
    action_high: ArrayLike | None = None,
    verbose: bool = False,
    callback: Callable[[ForestStats], None] | None = None,
    workers: int | None = None,
    self_loops: SelfLoops = "bootstrap",
) -> RLJCForest:
    """Bagged joint trees: ``n_trees`` fits of :func:`rljc_jax.fit`, each on its own bootstrap
    of ``data`` (the bootstraps of :func:`rljc_jax.fit_forest` for the same seed), averaged.

    Args:
      data: the database, as for :func:`rljc_jax.fit`.
      config: every tree's gate and FQI settings (default :data:`BAGGED_CONFIG`); ``seed``
        draws the bootstraps (and is each tree's seed).
      n_trees: trees of the forest.
      bootstrap: each tree learns from a bootstrap of the database (else every tree from all of
        it: ``n_trees`` copies of ``rj.fit``'s tree).
      subsample: instead of a bootstrap, each tree learns from this fraction of the database,
        drawn without replacement (no interaction twice: the t-test's samples stay
        independent, where a bootstrap's copies of one interaction have identical residuals).
      action_low, action_high: the action box (default: the whole database's range).
      verbose: one progress line per tree.
      callback: called after each tree with a :class:`ForestStats` (``iteration``: the tree's
        index, ``mean_leaves``: its leaves, ``rounds``: its outer iterations,
        ``residual_variance``: its last residual variance, ``seconds``: its fit), in tree
        order.
      workers: trees fitted at once, in threads (default 1: one after the other; 2 on a 2-core
        machine is 1.23x faster warm, ``benchmarks/bench_bagging.py``). The fits are
        independent and each is deterministic, so the forest does not depend on it; the first
        tree is fitted alone (it compiles the kernels).
      self_loops: as for :func:`rljc_jax.fit_forest`: ``"bootstrap"`` (default) values a move
        whose next percept equals its percept like any other; ``"stay"`` gives it the target
        ``r / (1 - gamma)`` in every tree's FQI (the move made terminal with that reward,
        :func:`rljc_jax._prep.staying`), so a blocked move no longer feeds its class's own value
        back into its target (``docs/studies/forests.md``, blocked moves staying for the bagged
        trees).
    Returns:
      an :class:`~rljc_jax.forest_model.RLJCForest` (``growth == "fixed-point"``).
    """
    config = BAGGED_CONFIG if config is None else config
    if not isinstance(config, RLJCConfig):
        raise TypeError(f"config must be an RLJCConfig, got {type(config).__name__}")
    if isinstance(n_trees, bool) or not isinstance(n_trees, (int, np.integer)) or n_trees < 1:
        raise ValueError(f"fit_bagged: n_trees must be an int >= 1, got {n_trees!r}")
    workers = _check_workers(workers)
    if self_loops not in CHOICES["self_loops"]:
        raise ValueError(f"fit_bagged: self_loops must be one of {CHOICES['self_loops']}, got "
                         f"{self_loops!r}")  # fmt: skip
    if subsample is not None and (
        isinstance(subsample, bool) or not isinstance(subsample, (int, float))
        or not 0.0 < subsample <= 1.0
    ):  # fmt: skip
        raise ValueError(f"fit_bagged: subsample must be a fraction in (0, 1], got {subsample!r}")
    prep, host = _prep.prepare(data, discrete=False)  # validates the database once
    low, high = _prep.check_action_bounds(host.action, action_low, action_high)
    if self_loops == "stay":  # the bounds from the moves as given
        prep, host = _prep.staying(prep, host, config.gamma)
    key = jax.random.key(config.seed)
    if subsample is None:
        idx = np.asarray(tree_samples(key, int(n_trees), prep.n, bootstrap))
    else:
        idx = _subsamples(key, int(n_trees), prep.n, subsample)

    def one(b):  # independent fits: the paper's outer loop, once per tree
        t0 = time.perf_counter()
        # every tree on rows of the one prepared database: one set of kernel shapes, so the
        # trees after the first compile (almost) nothing
        sub, sub_host = _prep.subset(prep, host, idx[b])
        model = fit_prepared(sub, sub_host, config, low, high)
        last = model.history[-1]
        stats = ForestStats(
            iteration=b, mean_leaves=float(model.n_leaves), rounds=int(last.iteration) + 1,
            residual_variance=float(last.residual_variance), value_change=float("nan"),
            seconds=time.perf_counter() - t0,
        )  # fmt: skip
        return model, stats

    models, history = [], []

    def done(model, stats):
        history.append(stats)
        models.append(model)
        if verbose:
            print(f"tree {stats.iteration + 1:3d}/{n_trees}: {model.n_leaves:6d} leaves, "
                  f"{stats.rounds:4d} outer iterations, {stats.seconds:7.2f} s",
                  flush=True)  # fmt: skip
        if callback is not None:
            callback(stats)

    done(*one(0))  # alone: it compiles the kernels the others reuse
    with ThreadPoolExecutor(max_workers=workers) as pool:  # the rest, in tree order
        for model, stats in pool.map(one, range(1, int(n_trees))):
            done(model, stats)
    cap = max(m.tree.capacity for m in models)
    trees = []
    for m in models:
        t = m.tree.copy()
        t._grow_to(cap)  # one capacity for the stack (padding as JointTree documents it)
        trees.append(t)
    values = np.zeros((len(models), cap // 2), np.float32)
    for b, m in enumerate(models):
        values[b, : m.n_leaves] = m.leaf_values
    return RLJCForest(
        arrays={k: np.stack([getattr(t, k) for t in trees]) for k in JointTree.ARRAY_FIELDS},
        values=values,
        n_nodes=np.array([t.n_nodes for t in trees], np.int32),
        tree_leaves=np.array([m.n_leaves for m in models], np.int32),
        config=config, action_low=np.asarray(low, np.float32),
        action_high=np.asarray(high, np.float32), vocab_size=prep.vocab_size,
        real_dim=prep.real_dim, has_bits=prep.bits is not None, history=history,
        n_samples=prep.n, bootstrap=bool(bootstrap) and subsample is None, growth="fixed-point",
        targets="per-tree",  # each rj.fit tree has its own FQI
        self_loops=self_loops,
    )  # fmt: skip
