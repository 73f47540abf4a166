"""``rljc_jax._scan``: the counts' cumulative sum against ``np.cumsum``."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import seeds
from hypothesis import given, settings
from hypothesis import strategies as st


@settings(max_examples=40, deadline=None)
@given(seeds, st.sampled_from([1, 2, 16, 17, 100, 128, 129, 2048, 10_000, 16_384, 16_385]),
       st.sampled_from([1, 2, 9]))  # fmt: skip
def test_count_cumsum_is_cumsum(seed, n, top):
    """``_scan.count_cumsum`` (triangular matrix products, exact in float32) equals
    ``np.cumsum`` for counts, at every form's sizes (and their edges), alone and vmapped."""
    from rljc_jax._scan import count_cumsum

    rng = np.random.default_rng(seed)
    x = rng.integers(0, top + 1, n).astype(np.int32)
    total = int(x.sum()) + 1
    want = np.cumsum(x)
    got = np.asarray(jax.jit(count_cumsum, static_argnums=1)(jnp.asarray(x), total))
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, want)
    pair = jnp.asarray(np.stack([x, x[::-1]]))
    both = np.asarray(jax.jit(jax.vmap(lambda v: count_cumsum(v, total)))(pair))
    np.testing.assert_array_equal(both, np.stack([want, np.cumsum(x[::-1])]))


def test_count_cumsum_keeps_cumsum_past_float32s_integers():
    """A total of 2**24 or more (float32 no longer holds every integer) takes ``jnp.cumsum``."""
    from rljc_jax._scan import count_cumsum

    x = np.full(1000, 2**15 + 1, np.int32)  # odd partial sums up to 3.3e7 > 2**24
    got = np.asarray(count_cumsum(jnp.asarray(x), int(x.sum())))
    np.testing.assert_array_equal(got, np.cumsum(x))
    # the matrix form (a total claimed under 2**24) would round them: the guard matters
    wrong = np.asarray(count_cumsum(jnp.asarray(x), 2**24 - 1))
    assert not np.array_equal(wrong, np.cumsum(x))
