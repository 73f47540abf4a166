"""A slow, obviously-correct NumPy/Python oracle of RLJC (loops allowed, float64).

Every function walks the tree node by node and the data sample by sample, straight from the
paper's definitions, so that the fast JAX kernels can be tested against it on small cases.
``fit`` has the signature of :func:`rljc_jax.fit`. Conventions shared with the kernels (and
documented there): empty leaves keep their starting value; candidate thresholds are midpoints
of consecutive distinct values (the upper value when the float32 midpoint rounds down); ties
between equal scores go to BIT, then REAL, then ACTION, then the lower index and threshold.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats

from ..tree import ACTION, BIT, LEAF, REAL, JointTree
from ..types import RLJCConfig, Transitions, validate_transitions

__all__ = [
    "test",
    "assign_leaves",
    "compatible_leaves",
    "fqi",
    "residuals",
    "best_split",
    "fit",
    "ReferenceModel",
]


def test(tree: JointTree, node: int, bits_row, real_row, action_row) -> bool:
    """Eq. (12) at one node, for one sample."""
    kind, idx, thr = int(tree.kind[node]), int(tree.index[node]), float(tree.threshold[node])
    if kind == BIT:
        return bits_row is not None and idx in set(int(b) for b in bits_row)
    if kind == REAL:
        return real_row is not None and bool(float(real_row[idx]) < np.float32(thr))
    if kind == ACTION:
        return action_row is not None and bool(float(action_row[idx]) < np.float32(thr))
    return False


def _row(x, i):
    return None if x is None else x[i]


def assign_leaves(tree, bits, real, action) -> np.ndarray:
    n = (bits if bits is not None else real).shape[0]
    out = np.empty(n, np.int64)
    for i in range(n):
        node = 0
        while tree.kind[node] != LEAF:
            go = test(tree, node, _row(bits, i), _row(real, i), _row(action, i))
            node = tree.true_child[node] if go else tree.false_child[node]
        out[i] = tree.leaf_id[node]
    return out


def compatible_leaves(tree, bits, real) -> list[list[int]]:
    """Eq. (14) by recursive depth-first search: sorted leaf ids per percept."""
    n = (bits if bits is not None else real).shape[0]

    def walk(node, b, r, acc):
        kind = tree.kind[node]
        if kind == LEAF:
            acc.append(int(tree.leaf_id[node]))
        elif kind == ACTION:
            walk(tree.true_child[node], b, r, acc)
            walk(tree.false_child[node], b, r, acc)
        else:
            go = test(tree, node, b, r, None)
            walk(tree.true_child[node] if go else tree.false_child[node], b, r, acc)
        return acc

    return [sorted(walk(0, _row(bits, i), _row(real, i), [])) for i in range(n)]


def _v_next(r, compat):
    return np.array([max(r[l] for l in c) for c in compat])


def fqi(tree, data: Transitions, gamma, tol, max_iter, r0=None):
    """Eq. (16) with the per-class mean as ``learn``; returns ``(r, sweeps)``."""
    leaf = assign_leaves(tree, data.obs.bits, data.obs.real, data.action)
    compat = compatible_leaves(tree, data.next_obs.bits, data.next_obs.real)
    n_leaves = tree.n_leaves
    r = np.zeros(n_leaves) if r0 is None else np.array(r0[:n_leaves], np.float64)
    sweeps = 0
    for sweeps in range(1, max_iter + 1):  # noqa: B007 (returned)
        v = _v_next(r, compat)
        sums, counts = np.zeros(n_leaves), np.zeros(n_leaves)
        for t in range(len(leaf)):
            target = data.reward[t] + (0.0 if data.done[t] else gamma * v[t])
            sums[leaf[t]] += target
            counts[leaf[t]] += 1
        new = np.where(counts > 0, sums / np.maximum(counts, 1), r)
        delta = np.max(np.abs(new - r))
        r = new
        if delta < tol:
            break
    return r, sweeps


def residuals(tree, data: Transitions, r, gamma) -> np.ndarray:
    """Eq. (17), sample by sample."""
    leaf = assign_leaves(tree, data.obs.bits, data.obs.real, data.action)
    v = _v_next(r, compatible_leaves(tree, data.next_obs.bits, data.next_obs.real))
    return np.array(
        [
            r[leaf[t]] - data.reward[t] - (0.0 if data.done[t] else gamma * v[t])
            for t in range(len(leaf))
        ]
    )


def _sse(x):
    return float(np.sum((x - x.mean()) ** 2)) if len(x) else 0.0


def _threshold(lo, hi):
    mid = np.float32(0.5) * np.float32(lo) + np.float32(0.5) * np.float32(hi)
    return float(mid) if mid > np.float32(lo) else float(np.float32(hi))


def best_split(res, bits, real, action, config: RLJCConfig, cuts=None):
    """Candidates of Eq. (19) for one class (its samples only), scored by CART, t-tested.

    ``cuts``: optional, one ``u`` in ``[0, 1)`` per threshold column (REAL, then ACTION):
    random cuts, the column's only candidate the partition at ``lo + u * (hi - lo)``.

    Returns a dict with ``aliased``, ``accept``, ``kind``, ``index``, ``threshold``, ``score``,
    ``p_value``, ``n_candidates`` (``kind`` is LEAF when there is no candidate).
    """
    n = len(res)
    var = float(np.var(res)) if n else 0.0
    out = {
        "aliased": var > config.tau and n >= 2 * config.min_leaf_size,
        "accept": False,
        "kind": LEAF,
        "index": 0,
        "threshold": 0.0,
        "score": 0.0,
        "p_value": 1.0,
        "n_candidates": 0,
        "variance": var,
    }
    if not out["aliased"]:
        return out
    total = _sse(res)
    cands = []  # (kind, index, threshold, mask_true)
    if config.percept_splits and bits is not None:
        present = sorted({int(b) for row in bits for b in row if b >= 0})
        for f in present:
            cands.append((BIT, f, 0.0, np.array([f in set(row.tolist()) for row in bits])))
    columns = []
    if config.percept_splits and real is not None:
        columns += [(REAL, i, real[:, i]) for i in range(real.shape[1])]
    if config.action_splits and action is not None:
        columns += [(ACTION, i, action[:, i]) for i in range(action.shape[1])]
    for j, (kind, i, x) in enumerate(columns):
        values = np.unique(x.astype(np.float32))
        point = None
        if cuts is not None:
            u = np.float32(cuts[j])
            # rounded once, as the kernel's fused multiply-add
            lo, hi = np.float64(values[0]), np.float64(values[-1])
            point = np.float32(lo + np.float64(u) * (hi - lo))
        for lo, hi in zip(values[:-1], values[1:], strict=True):
            if point is not None and not lo < point <= hi:
                continue
            t = _threshold(lo, hi)
            cands.append((kind, i, t, x.astype(np.float32) < np.float32(t)))
    valid = [c for c in cands
             if config.min_leaf_size <= int(c[3].sum()) <= n - config.min_leaf_size]  # fmt: skip
    m = len(valid)
    out["n_candidates"] = m

    def best_of(candidates):  # the best candidate and its t-test, or None
        best = None
        for kind, i, t, mask in candidates:
            score = total - _sse(res[mask]) - _sse(res[~mask])
            if best is None or score > best[0]:
                best = (score, kind, i, t, mask)
        if best is None or best[0] <= 1e-12 * max(total, 1e-30):
            return None
        score, kind, i, t, mask = best
        a, b = res[mask], res[~mask]
        if len(a) + len(b) < 3:  # no degree of freedom left for a variance: no evidence
            p = 1.0
        elif _sse(a) + _sse(b) <= 1e-12 * total:  # both sides constant: exact decision
            p = 0.0 if abs(a.mean() - b.mean()) > 0 else 1.0
        else:
            with warnings.catch_warnings():  # nearly constant sides: scipy warns, the p is fine
                warnings.simplefilter("ignore", RuntimeWarning)
                p = float(stats.ttest_ind(a, b, equal_var=True).pvalue)
        level = config.alpha / max(m, 1) if config.bonferroni else config.alpha
        return dict(kind=kind, index=i, threshold=t, score=score, p_value=p, accept=p < level)

    best = best_of(valid)
    if best is None:
        return out
    if (config.action_alpha is not None and best["kind"] == ACTION
            and not best["p_value"] < config.action_alpha / max(m, 1)):  # fmt: skip
        # the stricter gate refuses the action test: the best percept test instead
        best = best_of([c for c in valid if c[0] != ACTION])
        if best is None:
            return out
    out.update(best)
    return out


class ReferenceModel:
    """What :func:`fit` returns: the tree, the values and the per-iteration history."""

    def __init__(self, tree, values, history):
        self.tree, self.values, self.history = tree, values, history

    @property
    def n_leaves(self):
        return self.tree.n_leaves

    def value(self, obs):
        return _v_next(self.values, compatible_leaves(self.tree, obs.bits, obs.real))


def fit(data: Transitions, config: RLJCConfig, action_low, action_high) -> ReferenceModel:
    """The outer loop of section 3, in plain Python (same signature as ``rljc_jax.fit``)."""
    data = validate_transitions(data)
    tree = JointTree.root(action_low, action_high, capacity=64)
    scale = max(1.0, float(np.abs(data.reward).max()))
    r = np.array([float(np.mean(data.reward))])
    history = []
    for k in range(config.max_iterations + 1):
        r, sweeps = fqi(tree, data, config.gamma, config.fqi_tol * scale, config.fqi_max_iter, r)
        res = residuals(tree, data, r, config.gamma)
        leaf = assign_leaves(tree, data.obs.bits, data.obs.real, data.action)
        decisions = []
        for lf in range(tree.n_leaves):
            idx = np.flatnonzero(leaf == lf)
            sub = best_split(
                res[idx],
                _take(data.obs.bits, idx),
                _take(data.obs.real, idx),
                data.action[idx],
                config,
            )
            if sub["accept"]:
                decisions.append((sub["score"], lf, sub))
        history.append(
            {
                "iteration": k,
                "n_leaves": tree.n_leaves,
                "splits": len(decisions),
                "fqi_iterations": sweeps,
            }
        )
        room = config.max_leaves - tree.n_leaves
        decisions.sort(key=lambda d: (-d[0], d[1]))
        decisions = sorted(decisions[:room], key=lambda d: d[1])
        if not decisions or k == config.max_iterations:
            break
        for _, lf, sub in decisions:
            _, new = tree.split(lf, sub["kind"], sub["index"], sub["threshold"])
            r = np.append(r, r[lf]) if new == len(r) else r
    return ReferenceModel(tree, r, history)


def _take(x, idx):
    return None if x is None else x[idx]
