"""``rljc_jax._special``: the t distribution's tail against scipy's."""

import jax.numpy as jnp
import numpy as np


def test_t_test_tail_is_scipys_at_every_segment_size():
    """The t-test's tail (``_special.t_two_sided``, not jax's float32 ``betainc``, which drifts
    up to 26x and below zero past 1e4 degrees of freedom) against scipy's, p above 1e-30:
    within 1e-3 up to 1e4 degrees of freedom, within 10 % beyond (the continued fraction's
    float32 limit there, measured at most 5.6 %); always in [0, 1]; exact at t = 0 and inf."""
    from scipy import stats

    from rljc_jax._special import t_two_sided

    rng = np.random.default_rng(0)
    df = np.exp(rng.uniform(0.0, np.log(2e6), 20_000)).round().astype(np.float32)
    t2 = np.exp(rng.uniform(np.log(1e-6), np.log(1e3), df.size)).astype(np.float32)
    got = np.asarray(t_two_sided(df, t2), np.float64)
    want = 2.0 * stats.t.sf(np.sqrt(t2.astype(np.float64)), df.astype(np.float64))
    assert ((got >= 0.0) & (got <= 1.0)).all()
    normal = want > 1e-30  # float32's range (smaller ones may round to 0)
    rel = np.abs(got - want)[normal] / want[normal]
    assert rel[df[normal] <= 1e4].max() < 1e-3
    assert rel.max() < 0.1
    edge = np.asarray(t_two_sided(jnp.float32([5.0, 5.0, 1e6]), jnp.float32([0.0, np.inf, 0.0])))
    np.testing.assert_array_equal(edge, [1.0, 0.0, 1.0])


def test_the_masked_tail_gives_the_unmasked_values_where_used():
    """``t_two_sided(df, t2, use, otherwise)`` (the split search's form: the loop runs only for
    the tested segments) gives the unmasked tail bit for bit where ``use``, and ``otherwise``
    elsewhere; ``t_test_pvalue``'s ``mask`` gives p = 1 outside it, the same p inside."""
    from rljc_jax._special import t_two_sided
    from rljc_jax.splits import t_test_pvalue

    rng = np.random.default_rng(1)
    df = np.exp(rng.uniform(0.0, np.log(1e5), 4096)).round().astype(np.float32)
    t2 = np.exp(rng.uniform(np.log(1e-4), np.log(50.0), df.size)).astype(np.float32)
    use = rng.uniform(size=df.size) < 0.3
    other = rng.uniform(size=df.size).astype(np.float32)
    full = np.asarray(t_two_sided(df, t2))
    got = np.asarray(t_two_sided(df, t2, jnp.asarray(use), jnp.asarray(other)))
    np.testing.assert_array_equal(got[use], full[use])
    np.testing.assert_array_equal(got[~use], other[~use])
    n1 = rng.integers(1, 50, df.size).astype(np.float32)
    n2 = rng.integers(1, 50, df.size).astype(np.float32)
    diff = rng.normal(size=df.size).astype(np.float32)
    within = (rng.uniform(size=df.size) * (n1 + n2)).astype(np.float32)
    within[::7] = 0.0  # the exact decisions of zero variance
    p = np.asarray(t_test_pvalue(n1, n2, diff, within))
    masked = np.asarray(t_test_pvalue(n1, n2, diff, within, mask=jnp.asarray(use)))
    np.testing.assert_array_equal(masked[use], p[use])
    assert (masked[~use] == 1.0).all()
