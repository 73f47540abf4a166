"""Forests of joint trees: stacked flat arrays and the kernels over them (``docs/design.md`` §10).

A forest of ``T`` joint trees is the nine arrays of :class:`~rljc_jax.tree.TreeArrays` with a
leading tree axis (``int32[T, C]``, ...; one node capacity ``C`` for all) and the per-leaf
values ``float32[T, C // 2]``. Its Q function is the mean of the trees',

    Q(s, a) = mean_b r_b[J_b(s, a)],

and every kernel here is one ``vmap`` over the tree axis of the single-tree walks.

The max over the action (Eq. 15 for a forest) is a max over a finite candidate set:

- one action component (``a = 1``): **exact**. For a percept, the compatible leaves of each
  tree (Eq. 14) partition the action interval; the mean is constant on every cell of the
  common refinement of those ``T`` partitions, and each cell starts at the lower bound of some
  compatible leaf. A sweep over the sorted lower bounds, accumulating each tree's change of
  value, gives the mean on every cell, hence the max and the cell that attains it (the greedy
  action is the cell's centre);
- several components: the centres of the action boxes of each tree's ``k`` best compatible
  leaves (by the tree's own value; ``k = CANDIDATES_PER_TREE``, so ``T * k`` candidates), each
  scored by the whole forest; then coordinate ascent from the best (``LINE_SWEEPS`` sweeps):
  along each component in turn, the exact max on the line through the current action (the
  same sweep as for one component, over the boxes that hold the action in every other
  component). Exact for one tree; for a forest it is a lower bound of the max
  (``tests/test_forest.py`` measures how close it comes on small cases against a dense grid).
  The ascent matters where a box leaves components untested: its centre is the middle of
  those components, and a forest of trees that each test a few of ``d = 8`` components would
  otherwise act with mean ``|a_i|`` of 0.2 where the task needs 1.
  Scoring every compatible box's centre instead (``T * M`` candidates) costs ``M / k`` times
  more, and ``M`` grows with the action tests: at ``d = 8`` on the hypercube that was 27 s of
  each FQI iteration (``docs/design.md`` §10). Each sweep sorts only the boxes on its line:
  at most :func:`line_width` per tree, compacted by one ``top_k`` (``T * line`` bounds
  instead of ``T * M``).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .tree import ACTION, BIT, LEAF, REAL, TreeArrays, compatible_width
from .walks import leaf_of, node_test
from .words import word_rows

__all__ = [
    "CANDIDATES_PER_TREE",
    "LINE_SWEEPS",
    "forest_q",
    "forest_compatible",
    "forest_max",
    "max_over_rows",
    "MaxPlan",
    "max_plan",
    "max_over_plan",
    "compatible_width",
    "line_width",
]


CANDIDATES_PER_TREE = 8
"""Candidate boxes per tree of the several-component max (the tree's best compatible leaves)."""
LINE_SWEEPS = 2
"""Sweeps of coordinate ascent over the components after the candidates (several components)."""


# ------------------------------------------------------------------------------- Q(s, a)
@jax.jit
def forest_q(trees: TreeArrays, values, bits, real, action):
    """``float32[n]``: the forest's Q of every (percept, action) pair (trees stacked on axis 0,
    ``values float32[T, Lc]``)."""
    bits = word_rows(bits)

    def one(tree, v):
        leaf = jax.vmap(leaf_of, in_axes=(None, 0, 0, 0))(tree, bits, real, action)
        return v[leaf]

    return jnp.mean(jax.vmap(one)(trees, values), axis=0)


# ------------------------------------------------------------------------------- C_J(s) per tree
def _compatible_in_order(tree, bits_row, real_row, stack_cap: int, width: int):
    """Compatible leaf ids of one percept in DFS order (true child first, so in one action
    dimension ascending along the action), padded with the leaf capacity; and their count
    (exact, unless the stack of ``stack_cap`` entries overflowed, which needs more than
    ``stack_cap`` compatible leaves: it then reads at least ``width + 1``, an overflow).

    The same walk as ``tree._fold_compatible``, with the leaf written by a scatter that drops
    non-leaves (no ``cond``: under ``vmap`` a ``cond`` would copy the whole row every step).
    """
    sentinel = tree.node_of_leaf.shape[0]

    def body(state):
        stack, sp, out, count, lost = state
        node = stack[sp - 1]
        sp = sp - 1
        is_leaf = tree.kind[node] == LEAF
        percept = (tree.kind[node] == BIT) | (tree.kind[node] == REAL)
        go_true = node_test(tree, node, bits_row, real_row, None)
        tc, fc = tree.true_child[node], tree.false_child[node]
        first = jnp.where(percept, jnp.where(go_true, tc, fc), fc)
        n_push = jnp.where(is_leaf, 0, jnp.where(percept, 1, 2))
        stack = stack.at[jnp.where(n_push > 0, sp, stack_cap)].set(first, mode="drop")
        stack = stack.at[jnp.where(n_push > 1, sp + 1, stack_cap)].set(tc, mode="drop")
        out = out.at[jnp.where(is_leaf, count, width)].set(tree.leaf_id[node], mode="drop")
        lost = lost | (sp + n_push > stack_cap)
        return (stack, jnp.minimum(sp + n_push, stack_cap), out,
                count + is_leaf.astype(jnp.int32), lost)  # fmt: skip

    state = (
        jnp.zeros((stack_cap,), jnp.int32),
        jnp.int32(1),
        jnp.full((width,), sentinel, jnp.int32),
        jnp.int32(0),
        jnp.bool_(False),
    )
    _, _, out, count, lost = jax.lax.while_loop(lambda s: s[1] > 0, body, state)
    return out, jnp.where(lost, jnp.maximum(count, width + 1), count)


@partial(jax.jit, static_argnames=("stack_cap", "width"))
def forest_compatible(trees: TreeArrays, bits, real, *, stack_cap: int, width: int):
    """``(rows int32[T, n, width], counts int32[T, n])``: each tree's compatible set of every
    percept in DFS order (see :func:`_compatible_in_order`); a count above ``width`` means the
    row overflowed (the caller widens). ``bits``: id rows or a ``words.word_bitmap``;
    ``stack_cap`` (from the depth) is cut to ``width`` (``tree.walk_stack``), so the count of
    an overflowing row may read just ``width + 1``."""
    bits = word_rows(bits)
    cap = min(stack_cap, max(2, width))
    per_percept = jax.vmap(_compatible_in_order, in_axes=(None, 0, 0, None, None))
    return jax.lax.map(lambda tree: per_percept(tree, bits, real, cap, width), trees)


# ------------------------------------------------------------------------------- the max
def _gather(table, rows):
    """``table[b, rows[b, i, m]]`` for a per-tree table ``[T, Lc, ...]`` and rows ``[T, n, M]``
    (the sentinel ``Lc`` reads row ``Lc - 1``: callers mask it)."""
    lc = table.shape[1]
    safe = jnp.minimum(rows, lc - 1)
    return jax.vmap(lambda t, r: t[r])(table, safe)


def _max_1d(low, high_full, values):
    """Exact max for one action component: ``low, values float32[T, n, M]`` (the valid entries
    of each row in ascending action order, the others ``low = +inf``) -> ``(value [n],
    action [n])``. Every call sorts the bounds; a caller that keeps the structure makes a
    :func:`max_plan` once instead."""
    t, n, m = low.shape
    valid = jnp.isfinite(low)
    # each tree's change of value at its bounds, from its previous valid (non-empty) leaf
    at = jnp.arange(m, dtype=jnp.int32)
    upto = jax.lax.cummax(jnp.where(valid, at, -1), axis=2)
    before = jnp.concatenate([jnp.full((t, n, 1), -1, jnp.int32), upto[..., :-1]], axis=2)
    prev = jnp.take_along_axis(values, jnp.maximum(before, 0), axis=2)
    delta = jnp.where(valid, values - jnp.where(before >= 0, prev, 0.0), 0.0)
    pos = jnp.moveaxis(low, 0, 1).reshape(n, t * m)
    delta = jnp.moveaxis(delta, 0, 1).reshape(n, t * m)
    pos, delta = jax.lax.sort((pos, delta), dimension=1, num_keys=1)  # stable
    total = jnp.cumsum(delta, axis=1) / t
    nxt = jnp.concatenate([pos[:, 1:], jnp.full((n, 1), jnp.inf, pos.dtype)], axis=1)
    last = (nxt != pos) & jnp.isfinite(pos)  # the value of a cell: after all its bounds
    q = jnp.where(last, total, -jnp.inf)
    best = jnp.argmax(q, axis=1)
    value = jnp.take_along_axis(q, best[:, None], axis=1)[:, 0]
    start = jnp.take_along_axis(pos, best[:, None], axis=1)[:, 0]
    end = jnp.take_along_axis(nxt, best[:, None], axis=1)[:, 0]
    end = jnp.where(jnp.isfinite(end), end, high_full)
    return value, 0.5 * (start + end)


def _inside(low, high, top, c):
    """``bool[T, n, M, a]``: per component, ``c [n, a]`` lies in the box (half-open, the full
    box's upper face closed: ``top``)."""
    x = c[None, :, None, :]
    return (low <= x) & ((x < high) | (top & (x <= high)))


def _line_search(low, high, values, valid, top, full_high, c, sweeps: int, line: int):
    """Coordinate ascent of the forest's Q from ``c [n, a]``: for each component in turn, the
    exact max along the line through ``c`` (the boxes that hold ``c`` in every other
    component partition that line, one tree at a time; :func:`_max_1d`), ``sweeps`` times
    over the components. Never lowers Q. ``line``: at most that many of a tree's boxes hold
    any line (:func:`line_width`); each tree's are compacted to that many, in ascending order,
    before the sweep's sort (``T * line`` entries instead of ``T * M``). Returns ``(value [n],
    c [n, a])``."""
    a, m = low.shape[-1], low.shape[2]
    line = max(1, min(int(line), m))

    def body(k, state):
        c, ins = state
        i = k % a
        other = (jnp.arange(a) != i).reshape(1, 1, 1, a)
        hold = jnp.all(ins | ~other, axis=-1) & valid  # holds c in every other component
        low_i = jnp.where(hold, jnp.take(low, i, axis=-1), jnp.inf)
        v_i = jnp.where(hold, values, 0.0)
        if line < m:  # the holding boxes (finite lows), ascending along the line
            neg, pick = jax.lax.top_k(-low_i, line)
            low_i, v_i = -neg, jnp.take_along_axis(v_i, pick, axis=2)
        _, x = _max_1d(low_i, jnp.take(full_high, i), v_i)
        c = c.at[:, i].set(x)
        ins_i = _inside(
            jnp.take(low, i, axis=-1)[..., None],
            jnp.take(high, i, axis=-1)[..., None],
            jnp.take(top, i, axis=-1)[..., None],
            x[:, None],
        )[..., 0]
        return c, jnp.where(other, ins, ins_i[..., None])

    c, ins = jax.lax.fori_loop(0, sweeps * a, body, (c, _inside(low, high, top, c)))
    hold = jnp.all(ins, axis=-1) & valid
    return jnp.mean(jnp.sum(jnp.where(hold, values, 0.0), axis=2), axis=0), c


def _max_boxes(low, high, values, full_high, per_tree: int, sweeps: int, line: int):
    """Candidate max for several components: the centres of each tree's ``per_tree`` best
    compatible boxes, scored by every tree, then ``sweeps`` of coordinate ascent from the
    best (:func:`_line_search`). ``low, high float32[T, n, M, a]``, ``values
    float32[T, n, M]``."""
    t, n, m, a = low.shape
    valid = jnp.all(jnp.isfinite(low), axis=-1)  # [T, n, M]
    c_low, c_high, c_ok = low, high, valid
    if per_tree < m:
        best = jax.lax.top_k(jnp.where(valid, values, -jnp.inf), per_tree)[1]  # [T, n, k]
        c_low = jnp.take_along_axis(low, best[..., None], axis=2)
        c_high = jnp.take_along_axis(high, best[..., None], axis=2)
        c_ok = jnp.take_along_axis(valid, best, axis=2)
    k = c_ok.shape[2]
    centre = 0.5 * (c_low + jnp.where(jnp.isfinite(c_high), c_high, c_low))
    cand = jnp.moveaxis(centre, 0, 1).reshape(n, t * k, a)  # [n, K, a]
    cand_ok = jnp.moveaxis(c_ok, 0, 1).reshape(n, t * k)
    top = high >= full_high.reshape(1, 1, 1, a)  # the upper face of the full box is closed

    def score(c):  # c [n, a] -> Q [n]: per tree, the compatible box that holds c
        hold = jnp.all(_inside(low, high, top, c), axis=-1) & valid  # [T, n, M]
        return jnp.mean(jnp.sum(jnp.where(hold, values, 0.0), axis=2), axis=0)

    q = jax.lax.map(score, jnp.moveaxis(cand, 1, 0))  # [K, n]
    q = jnp.where(cand_ok.T, q, -jnp.inf)
    best = jnp.argmax(q, axis=0)
    value = jnp.take_along_axis(q, best[None, :], axis=0)[0]
    action = jnp.take_along_axis(cand, best[:, None, None], axis=1)[:, 0]
    if sweeps:
        value, action = _line_search(low, high, values, valid, top, full_high, action, sweeps, line)
    return value, action


@partial(jax.jit, static_argnames=("stack_cap", "width", "per_tree", "sweeps", "line"))
def forest_max(trees: TreeArrays, values, bits, real, full_low, full_high, *, stack_cap: int,
               width: int, per_tree: int = CANDIDATES_PER_TREE, sweeps: int = LINE_SWEEPS,
               line: int | None = None):  # fmt: skip
    """``(value float32[n], action float32[n, a], overflow bool)``: the forest's max over the
    action of each percept and the action that attains it (see the module docstring);
    ``overflow`` says that some compatible set outgrew ``width`` (the result is then wrong:
    widen and call again)."""
    rows, counts = forest_compatible(trees, bits, real, stack_cap=stack_cap, width=width)
    value, action = max_over_rows(trees, values, rows, full_low, full_high, per_tree=per_tree,
                                  sweeps=sweeps, line=line)  # fmt: skip
    return value, action, jnp.max(counts) > width


def _row_bounds(trees: TreeArrays, rows):
    """The boxes of ``rows`` (``low, high float32[T, n, M, a]``, ``+inf`` where invalid) and
    their validity ``bool[T, n, M]``."""
    low, high = _gather(trees.action_low, rows), _gather(trees.action_high, rows)
    # padding (the sentinel leaf id Lc), and the empty boxes a hand-made tree may hold
    valid = (rows < trees.node_of_leaf.shape[1]) & jnp.all(low < high, axis=-1)
    low = jnp.where(valid[..., None], low, jnp.inf)
    high = jnp.where(valid[..., None], high, jnp.inf)
    return low, high, valid


class MaxPlan(NamedTuple):
    """What the exact one-component max of a fixed structure reads at every call (its values
    aside), each ``[n, W]``: every percept's compatible bounds in action order, cut to the
    most any percept has (``W``, a power of two; :func:`max_plan`)."""

    src: jax.Array  # int32: the bound's (tree, leaf) as ``tree * Lc + leaf``; ``T * Lc``: none
    prev: jax.Array  # int32: the same tree's previous valid leaf there (``T * Lc``: none)
    last: jax.Array  # bool: the last bound of its cell (where the cell's value is read)
    start: jax.Array  # float32: the bound (the cell's start; +inf past the valid ones)
    end: jax.Array  # float32: the next bound (the cell's end; +inf: the box's end)


@jax.jit
def _plan_width(trees: TreeArrays, rows):
    """The most valid compatible bounds of any percept, over all trees (int32 scalar)."""
    _, _, valid = _row_bounds(trees, rows)
    return jnp.max(jnp.sum(valid, axis=(0, 2)))


@partial(jax.jit, static_argnames=("width",))
def _max_plan(trees: TreeArrays, rows, *, width: int) -> MaxPlan:
    low, _, valid = _row_bounds(trees, rows)
    t, n, m = valid.shape
    lc = trees.node_of_leaf.shape[1]
    at = jnp.arange(m, dtype=jnp.int32)
    # each tree's previous valid (non-empty) leaf: its value is what a bound changes from
    upto = jax.lax.cummax(jnp.where(valid, at, -1), axis=2)
    before = jnp.concatenate([jnp.full((t, n, 1), -1, jnp.int32), upto[..., :-1]], axis=2)
    base = (jnp.arange(t, dtype=jnp.int32) * lc)[:, None, None]
    none = jnp.int32(t * lc)
    src = jnp.where(valid, base + jnp.minimum(rows, lc - 1), none)
    prev_leaf = jnp.take_along_axis(rows, jnp.maximum(before, 0), axis=2)
    prev = jnp.where(valid & (before >= 0), base + jnp.minimum(prev_leaf, lc - 1), none)
    flat = lambda x: jnp.moveaxis(x, 0, 1).reshape(n, t * m)  # noqa: E731
    # each percept's valid bounds first, in their order (by tree, then position): then a
    # stable sort of ``width`` bounds orders them as _max_1d's of all ``T * M``
    keep = flat(valid)
    slot = jnp.where(keep, jnp.cumsum(keep, axis=1, dtype=jnp.int32) - 1, width)
    row = jnp.arange(n, dtype=jnp.int32)[:, None]

    def packed(x, fill):
        out = jnp.full((n, width + 1), fill, x.dtype).at[row, slot].set(flat(x))
        return out[:, :width]

    pos, src, prev = jax.lax.sort(
        (packed(low[..., 0], jnp.inf), packed(src, none), packed(prev, none)),
        dimension=1, num_keys=1, is_stable=True,
    )  # fmt: skip
    nxt = jnp.concatenate([pos[:, 1:], jnp.full((n, 1), jnp.inf, pos.dtype)], axis=1)
    last = (nxt != pos) & jnp.isfinite(pos)
    return MaxPlan(src, prev, last, pos, nxt)


def max_plan(trees: TreeArrays, rows) -> MaxPlan:
    """The :class:`MaxPlan` of compatible rows ``int32[T, n, M]`` (one action component): the
    sort of every percept's ``T * M`` bounds along the action, made once for a structure;
    :func:`max_over_plan` then takes the exact max for any values in ``n * W`` work, ``W``
    the most valid bounds of a percept (a power of two) where :func:`max_over_rows` sorts
    and sums all ``T * M`` (most are padding: a row is as wide as the widest). One host read
    (the width)."""
    most = int(_plan_width(trees, rows))
    width = min(rows.shape[0] * rows.shape[2], max(1, 1 << (max(most, 1) - 1).bit_length()))
    return _max_plan(trees, rows, width=width)


@jax.jit
def max_over_plan(values, plan: MaxPlan, full_low, full_high):
    """:func:`max_over_rows` for one action component from a :class:`MaxPlan`: ``(value
    float32[n], action float32[n, 1])``, the same cells and values (the prefix sums run over
    ``W`` bounds instead of ``T * M``, the same adds in the same order)."""
    t = values.shape[0]
    table = jnp.concatenate([values.reshape(-1), jnp.zeros((1,), values.dtype)])
    delta = jnp.where(plan.src < t * values.shape[1], table[plan.src] - table[plan.prev], 0.0)
    total = jnp.cumsum(delta, axis=1) / t
    q = jnp.where(plan.last, total, -jnp.inf)
    best = jnp.argmax(q, axis=1)
    value = jnp.take_along_axis(q, best[:, None], axis=1)[:, 0]
    start = jnp.take_along_axis(plan.start, best[:, None], axis=1)[:, 0]
    end = jnp.take_along_axis(plan.end, best[:, None], axis=1)[:, 0]
    end = jnp.where(jnp.isfinite(end), end, full_high[0])
    action = jnp.clip(0.5 * (start + end), full_low[0], full_high[0])
    return value, action[:, None]


@partial(jax.jit, static_argnames=("per_tree", "sweeps", "line"))
def max_over_rows(trees: TreeArrays, values, rows, full_low, full_high, *,
                  per_tree: int = CANDIDATES_PER_TREE, sweeps: int = LINE_SWEEPS,
                  line: int | None = None):  # fmt: skip
    """The max of :func:`forest_max` from given compatible rows ``int32[T, n, M]`` (as
    :func:`forest_compatible` returns them): with the structure fixed, only ``values``
    changes between calls, and the walk of the trees is not repeated. ``per_tree`` and
    ``sweeps``: candidate boxes per tree and sweeps of coordinate ascent when the action has
    several components (see the module docstring). ``line``: a bound of any tree's boxes on
    one line (:func:`line_width`; ``None``: the row width), which makes the ascent's sweeps
    cost ``T * line`` instead of ``T * M`` per percept. For one component and a fixed
    structure, :func:`max_plan` / :func:`max_over_plan` sort once instead of every call."""
    low, high, valid = _row_bounds(trees, rows)
    v = jnp.where(valid, _gather(values, rows), 0.0)
    a = full_low.shape[0]
    if a == 1:
        value, act = _max_1d(low[..., 0], full_high[0], v)
        action = act[:, None]
    else:
        line = rows.shape[2] if line is None else line
        value, action = _max_boxes(low, high, v, full_high, per_tree, sweeps, line)
    action = jnp.clip(action, full_low[None, :], full_high[None, :])
    return value, action


# ------------------------------------------------------------------------------- static sizes
@partial(jax.jit, static_argnames=("action_dim", "depth"))
def _line_widths(trees: TreeArrays, *, action_dim: int, depth: int):
    def one(tree):
        is_leaf = (tree.kind == LEAF)[:, None]
        own = (tree.kind == ACTION)[:, None] & (
            tree.index[:, None] == jnp.arange(action_dim, dtype=jnp.int32)[None, :]
        )
        t, f = jnp.maximum(tree.true_child, 0), jnp.maximum(tree.false_child, 0)

        def sweep(_, w):  # bottom-up: after ``depth`` sweeps every node holds its bound
            return jnp.where(is_leaf, 1, jnp.where(own, w[t] + w[f], jnp.maximum(w[t], w[f])))

        w = jax.lax.fori_loop(0, depth, sweep, jnp.ones(is_leaf.shape[:1] + (action_dim,),
                                                        jnp.int32))  # fmt: skip
        return jnp.max(w[0])

    return jnp.max(jax.vmap(one)(trees))


def line_width(trees: TreeArrays, action_dim: int, depth: int) -> int:
    """The most leaves of any one tree that an axis-parallel line of the action box can cross,
    for any percept (host int; ``depth`` bounds the trees' depth): the compatible-width bound
    where only tests on the line's own component keep both children. Rounded up to a power of
    two, so that a growing forest compiles its sweeps a few times only."""
    w = int(_line_widths(trees, action_dim=int(action_dim), depth=max(1, int(depth))))
    return 1 << max(0, (w - 1).bit_length())
