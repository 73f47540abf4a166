"""The action screen (``rj.screen_actions``) and the forest's ``action_columns``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_percepts
from hypothesis import given, settings
from hypothesis import strategies as st

import rljc_jax as rj
from rljc_jax.envs import hypercube as hc
from rljc_jax.experiments.scaling_cube import cube_data
from rljc_jax.screen import (
    BINS,
    MIN_BIN,
    _centred_ranks,
    _statistic,
    component_pvalues,
    words_changed,
)
from rljc_jax.tree import ACTION


def _midranks(v):
    """0-based ranks of ``v``, ties sharing the mean of theirs (a loop: the oracle)."""
    order = np.argsort(v, kind="stable")
    ranks = np.empty(len(v))
    i = 0
    while i < len(v):
        j = i
        while j + 1 < len(v) and v[order[j + 1]] == v[order[i]]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j)
        i = j + 1
    return ranks


def _kruskal_sum(y, x, cell, lo, hi, cells):
    """Sum over the cells of Kruskal-Wallis' H over BINS bins of x (loops: the oracle)."""
    total, used = 0.0, 0
    for c in range(cells):
        m = cell == c
        if not m.any():
            continue
        r = _midranks(y[m])
        r = r - r.mean()
        b = np.clip(np.floor((x[m] - lo) / (hi - lo) * BINS), 0, BINS - 1).astype(int)
        n_b = np.array([np.sum(b == k) for k in range(BINS)])
        denom = np.sum(r * r)
        if np.any(n_b < MIN_BIN) or denom <= 0:
            continue
        between = sum(n_b[k] * r[b == k].mean() ** 2 for k in range(BINS))
        total += (m.sum() - 1) * between / denom
        used += 1
    return total, used


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_ranks_and_kruskal_wallis_sum_against_loops(seed):
    rng = np.random.default_rng(seed)
    n, cells = 120, 5
    y = np.round(rng.normal(size=n), 1).astype(np.float32)  # ties on purpose
    cell = rng.integers(0, cells, n).astype(np.int32)
    x = rng.uniform(size=n).astype(np.float32)
    r, denom = _centred_ranks(jnp.asarray(y), jnp.asarray(cell), cells)
    for c in range(cells):
        m = cell == c
        want = _midranks(y[m]) - _midranks(y[m]).mean()
        np.testing.assert_allclose(np.asarray(r)[m], want, atol=1e-4)
    t, used = _statistic(r, denom, jnp.asarray(x), jnp.asarray(cell), 0.0, 1.0, cells)
    want_t, want_used = _kruskal_sum(y, x, cell, 0.0, 1.0, cells)
    assert int(used) == want_used
    np.testing.assert_allclose(float(t), want_t, rtol=1e-4, atol=1e-4)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_words_changed_is_the_size_of_the_symmetric_difference(seed):
    rng = np.random.default_rng(seed)
    a, b = random_percepts(rng, 30).bits, random_percepts(rng, 30).bits
    got = np.asarray(words_changed(jnp.asarray(a), jnp.asarray(b)))
    want = [len(set(r[r >= 0]) ^ set(s[s >= 0])) for r, s in zip(a, b, strict=True)]
    np.testing.assert_array_equal(got, want)


@pytest.mark.slow  # permutation p-values of many null draws
def test_the_pvalues_find_the_dependence_and_are_calibrated_under_the_null():
    """``y`` follows component 0 (a cyclic bump: a median cut would miss it), not 1. Under the
    null the p-values spread over (0, 1)."""
    rng = np.random.default_rng(0)
    n, cells = 4000, 20
    cell = rng.integers(0, cells, n).astype(np.int32)
    x = rng.uniform(size=(n, 2)).astype(np.float32)
    y = np.cos(2 * np.pi * x[:, 0]) * 0.5 + rng.standard_t(2, n) + cell  # heavy tails
    y = y.astype(np.float32)
    both = jnp.asarray(np.stack([cell, cell]))
    box = jnp.zeros(2), jnp.ones(2)
    p, z, used = component_pvalues(jax.random.key(0), jnp.asarray(y)[None], both,
                                   jnp.asarray(x), *box, num_cells=cells)  # fmt: skip
    assert p[0] < 1e-6 and p[1] > 0.01 and list(np.asarray(used)) == [cells, cells]
    null = []
    for k in range(20):
        y0 = (rng.standard_t(2, n) + cell).astype(np.float32)[None]
        p0 = component_pvalues(jax.random.key(k), jnp.asarray(y0), both, jnp.asarray(x),
                               *box, num_cells=cells)[0]  # fmt: skip
        null += list(np.asarray(p0))
    assert 0.3 < np.mean(null) < 0.7 and np.mean(np.array(null) < 0.05) < 0.15


def _cube_with_an_ignored_component(n=4000, seed=0):
    data = cube_data(hc.make_cube(2), n, seed)
    extra = np.random.default_rng(seed).uniform(-1.0, 1.0, (n, 1)).astype(np.float32)
    action = np.concatenate([np.asarray(data.action), extra], axis=1)
    return rj.Transitions(data.obs, action, data.reward, data.next_obs, data.done)


BOX = dict(action_low=[-1.0] * 3, action_high=[1.0] * 3)


@pytest.mark.slow  # a full pilot fit and screen
def test_the_screen_keeps_the_cube_components_and_drops_the_ignored_one():
    data = _cube_with_an_ignored_component()
    screen = rj.screen_actions(data, rj.RLJCConfig(gamma=hc.GAMMA), **BOX)
    assert screen.columns == (0, 1)
    assert screen.p_values[:2].max() < 1e-6 and screen.p_values[2] > screen.alpha
    assert len(screen.cells) == 3 and min(screen.cells) > 1


@pytest.mark.slow  # a full pilot fit and screen
def test_the_forest_never_tests_a_column_outside_action_columns(tmp_path):
    data = _cube_with_an_ignored_component(2000)
    conf = rj.FOREST_CONFIG.replace(gamma=hc.GAMMA)
    kw = dict(iterations=4, **BOX)
    free = rj.fit_forest(data, conf, 2, **kw)
    kept = rj.fit_forest(data, conf, 2, action_columns=[0, 1], **kw)
    on = lambda m, c: np.sum((m.arrays["kind"] == ACTION) & (m.arrays["index"] == c))  # noqa: E731
    assert on(free, 2) > 0 and on(kept, 2) == 0 and on(kept, 0) > 0 and on(kept, 1) > 0
    # its Q does not move with the column, and its greedy action puts it mid-range
    action = np.asarray(data.action[:200]).copy()
    q0 = kept.q(data.obs.take(np.arange(200)), action)
    action[:, 2] = -action[:, 2]
    np.testing.assert_array_equal(kept.q(data.obs.take(np.arange(200)), action), q0)
    np.testing.assert_allclose(kept.act(data.obs.take(np.arange(20)))[:, 2], 0.0, atol=1e-6)
    kept.save(tmp_path / "kept.npz")
    assert kept.action_columns == (0, 1) and rj.load(tmp_path / "kept.npz").action_columns == (0, 1)
    # every column allowed: the forest of no mask
    every = rj.fit_forest(data, conf, 2, action_columns=(2, 0, 1), **kw)
    for k, v in free.arrays.items():
        np.testing.assert_array_equal(every.arrays[k], v)
    np.testing.assert_array_equal(every.values, free.values)


@pytest.mark.parametrize("columns", [(3,), (0, 0), "01", (True,), 1.5, (0.5,)])
def test_bad_action_columns_are_one_line_errors(columns):
    with pytest.raises(ValueError, match="action_columns"):
        rj.fit_forest(_cube_with_an_ignored_component(200), None, 1, iterations=1,
                      action_columns=columns, **BOX)  # fmt: skip


def test_bad_screen_arguments_are_one_line_errors():
    data = _cube_with_an_ignored_component(200)
    for alpha in (0.0, 1.0, True, "0.1"):
        with pytest.raises(ValueError, match="alpha"):
            rj.screen_actions(data, alpha=alpha, **BOX)
    with pytest.raises(TypeError, match="pilot"):
        rj.screen_actions(data, pilot="tree", **BOX)
