"""``rljc_jax.rljc``: the learner's step and a whole fit against the NumPy oracle
(``rljc_jax.testing.reference``)."""

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_data, random_tree

from rljc_jax import RLJCConfig
from rljc_jax._prep import prepare
from rljc_jax.rljc import RLJCLearner
from rljc_jax.testing import reference
from rljc_jax.tree import ACTION


@pytest.mark.parametrize("guess", ["too small", "too large"])
def test_a_step_with_a_wrong_fqi_size_guess_gives_the_exact_evaluation_and_choice(guess):
    """``RLJCLearner.step`` solves at the last iteration's FQI size and checks it against the
    fold's counts in its one transfer; a wrong guess is redone at the right size: the values,
    residuals and choice equal those of ``evaluate`` (which reads the counts first) and a
    separate search."""
    from rljc_jax.learner import read_choice, search_segments
    from rljc_jax.rljc import fqi_cap

    rng = np.random.default_rng(5)
    tree = random_tree(rng, 6)
    data = random_data(rng, n=3000)
    config = RLJCConfig(gamma=0.9, min_leaf_size=2)
    prep, _ = prepare(data)
    r0 = np.zeros(tree.leaf_capacity, np.float32)
    learner = RLJCLearner(prep, config, tree, tree.full_low, tree.full_high)
    want = learner.evaluate(r0)
    packed = search_segments(prep, config, learner.scalars, want.residual, want.segment,
                             tree.leaf_capacity, prep.action, learner.assignment.orders,
                             jnp.zeros((0,), jnp.float32))  # fmt: skip
    want_choice, _ = read_choice(packed, tree.leaf_capacity)
    right = learner.cap  # the first step's guess: the smallest size, right for this tree
    learner.cap = 2 if guess == "too small" else prep.n  # below the live groups / a size up
    assert want.n_groups > 2 and fqi_cap(want.n_groups, prep.n) < prep.n
    got, choice = learner.step(r0)
    np.testing.assert_array_equal(got.values, want.values)
    np.testing.assert_array_equal(got.residual, want.residual)
    assert (got.fqi_iterations, got.fqi_delta, got.n_groups) == (
        want.fqi_iterations, want.fqi_delta, want.n_groups)  # fmt: skip
    for name, value in want_choice.items():
        np.testing.assert_array_equal(choice[name], value, err_msg=name)
    assert learner.cap == right


def test_full_fit_matches_oracle_on_a_small_task():
    rng = np.random.default_rng(3)
    n = 120
    s = rng.integers(0, 4, n)
    a = np.round(rng.uniform(0, 1, (n, 1)), 3).astype(np.float32)
    s2 = np.clip(np.where(a[:, 0] < 0.5, s - 1, s + 1), 0, 4)
    done = s2 == 4
    bits = np.where(np.arange(5)[None] == s[:, None], np.arange(5)[None], -1).astype(np.int32)
    bits2 = np.where(np.arange(5)[None] == s2[:, None], np.arange(5)[None], -1).astype(np.int32)
    from rljc_jax import Percepts, Transitions, fit

    data = Transitions(Percepts(bits=bits), a, done.astype(np.float32), Percepts(bits=bits2), done)
    config = RLJCConfig(min_leaf_size=3)
    model = fit(data, config, [0.0], [1.0])
    ref = reference.fit(data, config, [0.0], [1.0])
    # Equal-score candidates (e.g. "word 0 present" and "word 1 present" in a class holding
    # exactly states 0 and 1) may be broken differently by float32 rounding, so compare the
    # learned functions, not the node labels.
    assert model.n_leaves == ref.n_leaves
    assert model.n_action_tests == ref.tree.n_tests((ACTION,))
    q_ref = ref.values[reference.assign_leaves(ref.tree, bits, None, a)]
    np.testing.assert_allclose(model.q(data.obs, a), q_ref, atol=1e-4)
    live = ~done  # a terminal percept (state 4) is never bootstrapped: its value is arbitrary
    np.testing.assert_allclose(
        model.value(data.next_obs)[live], ref.value(data.next_obs)[live], atol=1e-4
    )
    np.testing.assert_allclose(np.sort(model.leaf_values), np.sort(ref.values), atol=1e-4)
