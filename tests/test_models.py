"""``rljc_jax.models``: a hand-made model's walks."""

import numpy as np

from rljc_jax.tree import BIT


def test_a_hand_made_model_testing_a_word_past_its_vocabulary_walks_it_right():
    """The policies' bitmaps cover every word the trees test, whatever ``vocab_size`` says."""
    import rljc_jax as rj
    from rljc_jax import Percepts
    from rljc_jax.tree import JointTree

    t = JointTree.root(np.zeros(1), np.ones(1), capacity=16)
    t.split(0, BIT, 40, 0.0)
    vals = np.zeros(t.leaf_capacity, np.float32)
    vals[0] = 1.0  # the leaf of percepts with word 40
    obs = Percepts(bits=np.array([[40, -1], [3, -1]], np.int32))
    low, high = np.zeros(1, np.float32), np.ones(1, np.float32)
    for vocab in (41, 12):
        m = rj.RLJCModel(t, vals, rj.RLJCConfig(), low, high, vocab, 0, True)
        np.testing.assert_array_equal(m.value(obs), [1.0, 0.0])
        np.testing.assert_array_equal(m.best_leaf(obs), [0, 1])
