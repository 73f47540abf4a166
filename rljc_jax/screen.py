"""Which action components matter: a global relevance test before a forest grows.

A forest's loose gate grows classes down to a few samples, where the best candidate test is
noise on whichever column; on a task whose dynamics ignore some action components, about one
in four of its action tests lands on them (``docs/studies/action_dimensionality.md``). Each
such test is chosen among many, so no per-class gate tells noise from signal there without
also stopping the relevant deep tests. Whether a component matters *at all* is a different,
global question, and it has a clean test:

1. fit the paper's strict tree (``rj.fit``: the pilot) and take its fixed-point targets
   ``y = r + gamma (1 - done) V(s')``;
2. for each component ``j``, grow one tree on ``y`` (the pilot's gate) that may test every
   percept feature and every other action component, but not ``j``: its classes are the
   *cells* of ``j``, chosen without looking at ``a_j`` (the ``a`` trees grow at once, as a
   forest's do);
3. in every cell, the Kruskal-Wallis statistic of a *response* over ``BINS`` equal bins of
   ``a_j`` (ranks: robust to a rare large reward; bins: any shape of dependence, a heading's
   cyclic one included). The responses are ``y`` and what the move changed in the percept:
   each real component's ``s'_k - s_k``, the number of visual words ``s`` and ``s'`` do not
   share (the pilot's coarse value alone misses the components it does not resolve);
4. sum the statistic over the cells, calibrate the sum by ``PERMUTATIONS`` random
   permutations of ``a_j`` over the database (when ``a_j`` changes neither the targets nor
   the percept and was drawn independently of the rest, it is exchangeable: the permutation
   law is exact whatever the response's distribution), take the normal tail, and the
   smallest p-value over the responses times their number; keep the components under
   ``alpha``. The level is per component, not family-wise: a component kept for nothing
   costs the forest some noise tests, one dropped for nothing costs it the component.

The cells of ``j`` keep the whole effect of ``a_j`` given the percept and the other
components (a joint tree free to test ``a_j`` would have absorbed much of it), and the other
components' effects, which would drown a weak one, are split off; the sum over hundreds of
cells finds an effect too weak for any one cell. The test assumes that the data's action
components were drawn independently of the percept (random exploration), as random
interactions are.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from . import _prep
from .forest_fit import grow_on_targets
from .models import RLJCModel
from .rljc import fit_prepared
from .types import RLJCConfig, Transitions
from .words import PAD_KEY

__all__ = ["ActionScreen", "screen_actions", "component_pvalues", "BINS", "MIN_BIN", "PERMUTATIONS"]

BINS = 4
"""Equal-width bins of each action component's range in a cell's Kruskal-Wallis statistic."""
MIN_BIN = 3
"""A cell takes part in a component's test when each of its bins holds this many samples."""


@dataclass(frozen=True)
class ActionScreen:
    """The result of :func:`screen_actions`."""

    columns: tuple[int, ...]  # the action components kept (ascending)
    p_values: np.ndarray  # float64[a], each component's p-value
    alpha: float  # the level (kept: p < alpha)
    cells: tuple[int, ...]  # the cells of each component
    pilot: RLJCModel


PERMUTATIONS = 64
"""Random permutations of a component that calibrate its statistic (the null distribution)."""


def _centred_ranks(y, cell, num_cells: int):
    """``float32[n]``: each sample's mid-rank of ``y`` within its cell (ties share the mean
    of their ranks) minus the cell's mean rank, and ``float32[num_cells]``: each cell's sum of
    squares of those (the Kruskal-Wallis denominator, ties included)."""
    n = y.shape[0]
    order = jnp.lexsort((y, cell))
    ys, cs = y[order], cell[order]
    pos = jnp.arange(n, dtype=jnp.float32)
    new = jnp.concatenate([jnp.ones((1,), bool), (ys[1:] != ys[:-1]) | (cs[1:] != cs[:-1])])
    tie = jnp.cumsum(new) - 1  # the (cell, value) group of each sorted sample
    mid = 0.5 * (jax.ops.segment_min(pos, tie, n) + jax.ops.segment_max(pos, tie, n))[tie]
    start = jax.ops.segment_min(pos, cs, num_cells)[cs]
    count = jax.ops.segment_sum(jnp.ones_like(pos), cs, num_cells)[cs]
    centred = (mid - start) - 0.5 * (count - 1.0)  # rank (0-based) minus the mean rank
    r = jnp.zeros((n,), jnp.float32).at[order].set(centred)
    return r, jax.ops.segment_sum(r * r, cell, num_cells)


def _statistic(r, denom, x, cell, lo, hi, num_cells: int):
    """The sum over the cells of Kruskal-Wallis' ``H`` of the centred ranks ``r`` over
    ``BINS`` equal bins of ``x`` (each ~ chi-square with ``BINS - 1`` degrees of freedom
    under the null), and the number of cells that took part."""
    seg = num_cells * BINS
    b = jnp.clip(jnp.floor((x - lo) / jnp.maximum(hi - lo, 1e-30) * BINS), 0, BINS - 1)
    g = cell * BINS + b.astype(jnp.int32)  # the (cell, bin) group of each sample
    n = jax.ops.segment_sum(jnp.ones_like(r), g, seg).reshape(num_cells, BINS)
    s = jax.ops.segment_sum(r, g, seg).reshape(num_cells, BINS)
    between = jnp.sum(s * s / jnp.maximum(n, 1.0), axis=1)  # sum_b n_b mean_b^2
    total = n.sum(axis=1)
    h = (total - 1.0) * between / jnp.maximum(denom, 1e-30)
    used = jnp.all(n >= MIN_BIN, axis=1) & (denom > 0)
    return jnp.sum(jnp.where(used, h, 0.0)), jnp.sum(used)


@partial(jax.jit, static_argnames=("num_cells",))
def component_pvalues(key, responses, cell, action, low, high, *, num_cells: int):
    """Per action component, the evidence over its cells that a response depends on it.

    For each response (the targets, what the move changed in the percept), the statistic is
    the sum over the cells of the Kruskal-Wallis statistic of the response (its ranks within
    the cell) over ``BINS`` equal bins of the component's range; it is calibrated by
    ``PERMUTATIONS`` random permutations of the component over the database (under the null,
    a component drawn independently of everything else is exchangeable): the p-value is the
    normal tail of the statistic against the permutations' mean and spread (a sum over
    hundreds of cells). Ranks make it robust to heavy-tailed responses (a rare reward); the
    permutations make it exact where the chi-square law of each cell is not (ties, small
    bins). A component's p-value is the smallest over the ``R`` responses, times ``R``.

    Args:
      key: the permutations' key.
      responses: float32[R, n]; cell: int32[a, n], each component's cell of each sample, in
        ``[0, num_cells)``.
      action: float32[n, a]; low, high: float32[a], the action box.
    Returns:
      ``(p float32[a], z float32[a, R], cells int32[a])``: the p-value, each response's
      statistic in standard deviations of the null above its mean, and the cells that took
      part (each bin with at least ``MIN_BIN`` samples).
    """
    n_resp = responses.shape[0]

    def one(k, x, cell, lo, hi):
        r, denom = jax.vmap(_centred_ranks, in_axes=(0, None, None))(responses, cell, num_cells)

        def stat(xx):
            return jax.vmap(_statistic, in_axes=(0, 0, None, None, None, None, None))(
                r, denom, xx, cell, lo, hi, num_cells
            )

        t, used = stat(x)
        perms = jax.vmap(lambda kk: jax.random.permutation(kk, x))(
            jax.random.split(k, PERMUTATIONS)
        )
        null = jax.lax.map(lambda xp: stat(xp)[0], perms)  # float32[PERMUTATIONS, R]
        z = (t - jnp.mean(null, axis=0)) / jnp.maximum(jnp.std(null, axis=0), 1e-12)
        p = 0.5 * jax.scipy.special.erfc(z / jnp.sqrt(2.0))
        return jnp.minimum(jnp.min(p) * n_resp, 1.0), z, jnp.max(used)

    keys = jax.random.split(key, action.shape[1])
    return jax.vmap(one, in_axes=(0, 1, 0, 0, 0))(keys, action, cell, low, high)


@jax.jit
def words_changed(bits, next_bits):
    """``float32[n]``: how many visual words a percept and the next do not share
    (``|w(s) ^ w(s')|``; canonical rows: ids without duplicates, ``PAD_KEY`` padding)."""
    k1, k2 = bits.shape[1], next_bits.shape[1]
    a = jnp.where((bits >= 0) & (bits < PAD_KEY), bits, -1 - jnp.arange(k1))
    b = jnp.where((next_bits >= 0) & (next_bits < PAD_KEY), next_bits,
                  -1 - k1 - jnp.arange(k2))  # fmt: skip
    both = jnp.sort(jnp.concatenate([a, b], axis=1), axis=1)  # the padding all distinct
    shared = jnp.sum(both[:, 1:] == both[:, :-1], axis=1)
    size = jnp.sum(a >= 0, axis=1) + jnp.sum(b >= 0, axis=1)
    return (size - 2 * shared).astype(jnp.float32)


def _responses(prep, y):
    """``float32[R, n]``: the targets ``y``, then what the move changed in the percept: each
    real component's ``s'_k - s_k`` and the number of visual words ``s`` and ``s'`` do not
    share."""
    out = [jnp.asarray(y, jnp.float32)]
    if prep.real is not None and prep.real.shape[1]:
        out += list((prep.next_real - prep.real).T)
    if prep.bits is not None and prep.bits.shape[1]:
        out.append(words_changed(prep.bits, prep.next_bits))
    return jnp.stack(out)


def screen_actions(
    data: Transitions,
    config: RLJCConfig | None = None,
    *,
    alpha: float = 0.01,
    action_low: ArrayLike | None = None,
    action_high: ArrayLike | None = None,
    pilot: RLJCModel | None = None,
) -> ActionScreen:
    """The action components that the targets or the percept's change depend on (module
    docstring).

    Args:
      data: the database (real actions ``float32[n, a]``, drawn independently of the percept).
      config: the pilot's config and the percept cells' gate (default: the paper's,
        ``RLJCConfig()``).
      alpha: a component is kept if its p-value is under ``alpha`` (per component).
      action_low, action_high: the action box (default: the data's range), as for ``rj.fit``.
      pilot: an already fitted tree on ``data`` to use instead of fitting one.
    Returns:
      an :class:`ActionScreen`; ``columns`` is what ``rj.fit_forest(action_columns=...)``
      takes.
    """
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0.0 < alpha < 1.0:
        raise ValueError(f"screen_actions: alpha must lie in (0, 1), got {alpha!r}")
    config = RLJCConfig() if config is None else config
    if not isinstance(config, RLJCConfig):
        raise TypeError(f"config must be an RLJCConfig, got {type(config).__name__}")
    prep, host = _prep.prepare(data, discrete=False)  # validates the database, once
    if pilot is None:
        box = _prep.check_action_bounds(host.action, action_low, action_high)
        pilot = fit_prepared(prep, host, config, *box)
    elif not hasattr(pilot, "value") or not hasattr(pilot, "config"):
        raise TypeError(f"screen_actions: pilot must be a fitted model, got {type(pilot).__name__}")
    v_next = jnp.asarray(pilot.value(data.next_obs), jnp.float32)
    y = prep.reward + jnp.where(prep.done, 0.0, pilot.config.gamma * v_next)
    low, high = np.asarray(pilot.action_low), np.asarray(pilot.action_high)
    # each component's cells: a tree on y with the pilot's gate that may not test it
    cell, n_cells, capacity = grow_on_targets(prep, config, y, ~np.eye(low.shape[0], dtype=bool))
    p, _, _ = component_pvalues(
        jax.random.key(config.seed), _responses(prep, y), cell, prep.action, jnp.asarray(low),
        jnp.asarray(high), num_cells=capacity,
    )  # fmt: skip
    p = np.asarray(p, np.float64)
    columns = tuple(int(j) for j in np.flatnonzero(p < alpha))
    return ActionScreen(columns=columns, p_values=p, alpha=float(alpha),
                        cells=tuple(int(c) for c in n_cells), pilot=pilot)  # fmt: skip
