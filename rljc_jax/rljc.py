"""RLJC (paper section 3): the joint percept-action learner of the outer loop, and ``fit``.

Each outer iteration ``k`` (``learner.run``): group the next percepts by compatible set
(Eq. 14), run Fitted Q Iteration to convergence (Eq. 16), compute the Bellman residuals
(Eq. 17), then split every aliased joint class that has a significant candidate (section 3.4).
What keeps an iteration cheap:

- the node capacity is sized once from the data (``n / min_leaf_size`` leaves at most, capped
  by ``max_leaves``), so kernel shapes do not change while the tree grows;
- the leaf of every interaction and the compatible set of every next percept are *refined*
  after each round of splits (``learner.Assignment``) instead of recomputed from the root;
- FQI iterates on per-leaf aggregates (``fqi.build_problem``), not on samples;
- the split search is one jitted call that scores only the aliased classes.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from . import _prep
from . import fqi as fqi_lib
from ._jit import quick_jit
from .fqi import build_problem, fqi, n_pairs, residuals, trim_problem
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
from .models import RLJCModel
from .tree import JointTree
from .types import RLJCConfig, Transitions

__all__ = ["fit", "fit_prepared", "RLJCLearner"]


def fqi_cap(size: int, n: int) -> int:
    """The static group and pair capacity of FQI for ``size`` live groups or pairs out of
    ``n`` interactions (``size <= n``: groups and pairs are padded to ``n``): x4 steps from
    ``max(1024, n / 64)``, and ``n`` itself once a step passes ``n / 2``. A few sizes, so a few
    compilations (three at 10k interactions), and sweeps that stay proportional to the tree
    there is (a sweep at the full size costs a 10k visual fit 20 % more)."""
    if not 0 <= size <= n:
        raise ValueError(f"fqi_cap: {size} live groups or pairs out of {n} interactions")
    b = max(1024, n // 64)
    while b < size:
        b *= 4
    return n if 2 * b > n else b


def hash_key(seed: int) -> np.ndarray:
    """The key data of ``jax.random.key(seed)`` (threefry: the seed's two 32-bit halves, the
    high one 0 without x64) as ``uint32[2]``, made on the host: ``jax.random.key`` compiles two
    small programs for it."""
    low = np.uint32(seed & 0xFFFFFFFF)
    x64 = jax.config.read("jax_enable_x64")
    high = np.uint32((seed >> 32) & 0xFFFFFFFF) if x64 else np.uint32(0)
    return np.array([high, low], np.uint32)


@quick_jit(static_argnames=("n_leaves_cap", "exact"))
def _fold(rows, overflow, weights, leaf, reward, done, *, n_leaves_cap: int, exact: bool = False):
    """Group the next percepts (Eq. 14) and fold the database into an FQI problem; with what
    the host reads, as one ``int32[4]``: the live group and pair counts (which size the FQI
    sweeps), the rows' ``overflow`` flag and whether the fast grouping met a hash collision
    (then the host folds again with ``exact``: that program compiles only if it happens)."""
    if exact:
        (group, table, n_groups), collision = fqi_lib.group_exact(rows, weights), False
    else:
        group, table, n_groups, collision = fqi_lib.group_fast(rows, weights)
    problem = build_problem(
        leaf, group, table, reward, done, n_leaves_cap=n_leaves_cap, n_groups_cap=rows.shape[0]
    )
    sizes = jnp.stack([n_groups, n_pairs(problem), overflow, collision]).astype(jnp.int32)
    return group, problem, sizes


@quick_jit(static_argnames=("n_groups_cap", "n_pairs_cap"))
def _solve(problem, group, leaf, reward, done, r0, gamma, tol, max_iter, sizes, *,
           n_groups_cap: int, n_pairs_cap: int):  # fmt: skip
    """Eq. (16) to convergence, then Eq. (17); with the scalars the host reads, ``float32[6]``:
    the fold's ``sizes`` (they say whether this cap was the right one), the FQI sweeps and
    the last change."""
    problem = trim_problem(problem, n_groups_cap, n_pairs_cap)
    r, sweeps, delta = fqi(problem, r0, gamma, tol, max_iter)
    res = residuals(r, leaf, group, problem.group_leaves, reward, done, gamma)
    scalars = jnp.stack([sweeps.astype(jnp.float32), delta])
    return r, res, jnp.concatenate([sizes.astype(jnp.float32), scalars])


class RLJCLearner:
    """The joint learner: a tree over (percept, action), per-leaf values ``float32[Lc]``."""

    def __init__(self, prep, config: RLJCConfig, tree: JointTree, low, high):
        self.prep, self.config, self.tree = prep, config, tree
        self.low, self.high = low, high
        self.scalars = Scalars.of(config, prep.reward_scale)
        self.hash_key = hash_key(config.seed)
        self.hash_weights: dict = {}  # row width -> the fold's hash weights, on the device
        self.columns = stacked_columns(
            prep.real, prep.action, config.percept_splits, config.action_splits
        )
        self.assignment = Assignment.compute(prep, tree, prep.action, 8, self.columns)
        self.cap = fqi_cap(0, prep.n)  # the FQI size of the last step (see ``step``)

    def _fold(self, exact: bool):
        a = self.assignment
        m = a.rows.shape[1]
        if m not in self.hash_weights:  # the rows' hash weights, made once per row width
            self.hash_weights[m] = jax.device_put(fqi_lib.hash_weights(self.hash_key, m))
        return _fold(
            a.rows, a.overflow, self.hash_weights[m], a.leaf, self.prep.reward, self.prep.done,
            n_leaves_cap=self.tree.leaf_capacity, exact=exact,
        )  # fmt: skip

    def _solve(self, fold, values, cap: int):
        group, problem, sizes = fold
        prep, c, a = self.prep, self.scalars, self.assignment
        return _solve(
            problem, group, a.leaf, prep.reward, prep.done, values, c.gamma, c.fqi_tol,
            c.fqi_max_iter, sizes, n_groups_cap=cap, n_pairs_cap=cap,
        )  # fmt: skip

    def _evaluation(self, r, res, n_groups, sweeps, delta) -> Evaluation:
        return Evaluation(
            values=r,
            residual=res,
            segment=self.assignment.segment,
            num_segments=self.tree.leaf_capacity,
            fqi_iterations=int(sweeps),
            fqi_delta=float(delta),
            n_groups=int(n_groups),
        )

    def _mend(self, overflow, collision, exact: bool) -> tuple[bool, bool]:
        """What a fold's flags call for: ``(fold again, exact grouping)``. An overflow (rare:
        a compatible set outgrew M) widens the rows; a hash collision (rarer: two different
        sets share a 32-bit hash) takes the exact grouping."""
        if overflow:
            self.assignment = self.assignment.widen(self.prep, self.tree)
            return True, exact
        return bool(collision), exact or bool(collision)

    def evaluate(self, values) -> Evaluation:
        """FQI to convergence and the residuals on the current tree, on its own (the fold's
        sizes read first, then the solve's scalars)."""
        again, exact = True, False
        while again:
            fold = self._fold(exact)
            n_groups, n_pairs, overflow, collision = np.asarray(fold[2]).tolist()
            again, exact = self._mend(overflow, collision, exact)
        cap = fqi_cap(max(n_groups, n_pairs), self.assignment.rows.shape[0])
        r, res, scalars = self._solve(fold, values, cap)
        sweeps, delta = np.asarray(scalars)[4:].tolist()
        return self._evaluation(r, res, n_groups, sweeps, delta)

    def step(self, values):
        """``evaluate`` then the split search, dispatched together and read in one transfer.

        The solve's static FQI size is the last iteration's (``self.cap``): the fold's live
        group and pair counts never decrease as the tree grows, so it is almost always the
        size they call for. The transfer brings those counts back with the choice; when they
        call for another size (a few times per fit), or the fold met an overflow or a hash
        collision, the work is done again as ``evaluate`` would have done it: the same result.
        """
        n = self.assignment.rows.shape[0]
        again, exact, cap = True, False, self.cap
        while again:
            fold = self._fold(exact)
            while True:
                r, res, scalars = self._solve(fold, values, cap)
                packed = search_segments(
                    self.prep, self.config, self.scalars, res, self.assignment.segment,
                    self.tree.leaf_capacity, self.prep.action, self.assignment.orders, scalars,
                )  # fmt: skip
                host, extra = read_choice(packed, self.tree.leaf_capacity)
                n_groups, n_pairs, overflow, collision, sweeps, delta = extra.tolist()
                if overflow or collision:
                    break
                need = fqi_cap(int(max(n_groups, n_pairs)), n)
                if need == cap:
                    break
                cap = need
            again, exact = self._mend(overflow, collision, exact)
        self.cap = cap
        return self._evaluation(r, res, n_groups, sweeps, delta), host

    def decide(self, choice: dict, room: int):
        n = self.tree.n_leaves
        leaves = select_best(choice["score"][:n], choice["accept"][:n], room)
        kind, index, threshold = choice["kind"], choice["index"], choice["threshold"]
        decisions = [
            Decision(int(l), int(kind[l]), int(index[l]), float(threshold[l])) for l in leaves
        ]
        return decisions, int(choice["aliased"][:n].sum())

    def refine(self, values, split_node, new_leaf):
        self.assignment, values = self.assignment.refine(
            self.prep, self.tree, self.prep.action, self.columns, split_node, new_leaf, values
        )
        return values

    def snapshot(self, values, history, complete, evaluation) -> RLJCModel:
        prep = self.prep
        return RLJCModel(
            tree=self.tree.copy(),
            values=values.copy(),
            config=self.config,
            action_low=self.low,
            action_high=self.high,
            vocab_size=prep.vocab_size,
            real_dim=prep.real_dim,
            has_bits=prep.bits is not None,
            history=history,
            complete=complete,
        )


def fit(
    data: Transitions,
    config: RLJCConfig | None = None,
    action_low: ArrayLike | None = None,
    action_high: ArrayLike | None = None,
    *,
    callback: Callable[[RLJCModel], None] | None = None,
    resume: RLJCModel | None = None,
    verbose: bool = False,
    capacity: int | None = None,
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
      capacity: the tree's starting node capacity (default: sized from the data so that it
        never has to double; a smaller one doubles as the tree grows, same result).
    """
    config = RLJCConfig() if config is None else config
    if not isinstance(config, RLJCConfig):
        raise TypeError(f"config must be an RLJCConfig, got {type(config).__name__}")
    prep, host = _prep.prepare(data, discrete=False)
    low, high = _prep.check_action_bounds(host.action, action_low, action_high)
    return fit_prepared(
        prep, host, config, low, high, callback=callback, resume=resume, verbose=verbose,
        capacity=capacity,
    )  # fmt: skip


def fit_prepared(prep, host, config: RLJCConfig, low, high, *, callback=None, resume=None,
                 verbose: bool = False, capacity: int | None = None) -> RLJCModel:  # fmt: skip
    """:func:`fit` on a database already validated and placed (``_prep.prepare`` or
    ``_prep.subset``), with a checked action box ``low, high: float32[a]``."""
    if resume is not None:
        _check_resume(resume, prep, low, high)
        tree, values, history = resume.tree.copy(), np.array(resume.values), list(resume.history)
    else:
        tree = JointTree.root(low, high, capacity=capacity or initial_capacity(prep.n, config))
        values = np.zeros(tree.leaf_capacity, np.float32)
        values[0] = float(np.mean(host.reward))
        history = []
    learner = RLJCLearner(prep, config, tree, low, high)
    return run(learner, values, history, config, callback=callback, verbose=verbose)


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
