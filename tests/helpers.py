"""Random trees and databases for the oracle tests (fixed shapes: no recompilation), and the
hypothesis strategies and settings they share."""

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st

from rljc_jax import Percepts, Transitions
from rljc_jax.tree import ACTION, BIT, REAL, JointTree

N, K, VOCAB, D, A = 48, 4, 12, 2, 2
CAPACITY = 64

seeds = st.integers(0, 2**31 - 1)
splits = st.integers(0, 14)  # the splits of a random tree
SETTINGS = settings(max_examples=25, deadline=None)


def random_tree(rng, n_splits: int, kinds=(BIT, REAL, ACTION)) -> JointTree:
    tree = JointTree.root(np.zeros(A), np.ones(A), capacity=CAPACITY)
    for _ in range(n_splits):
        leaf = int(rng.integers(tree.n_leaves))
        kind = int(rng.choice(kinds))
        if kind == BIT:
            tree.split(leaf, BIT, int(rng.integers(VOCAB)), 0.0)
        else:
            idx = int(rng.integers(D if kind == REAL else A))
            tree.split(leaf, kind, idx, float(np.round(rng.uniform(0.1, 0.9), 2)))
    return tree


def random_percepts(rng, n=N) -> Percepts:
    bits = rng.integers(-1, VOCAB, (n, K)).astype(np.int32)
    # sort and blank duplicates, as the sensor would hand them over
    bits = np.sort(bits, axis=1)
    bits[:, 1:][bits[:, 1:] == bits[:, :-1]] = -1
    real = np.round(rng.uniform(0, 1, (n, D)), 2).astype(np.float32)  # ties on purpose
    return Percepts(bits=bits, real=real)


def random_data(rng, n=N, terminal=0.2) -> Transitions:
    obs, next_obs = random_percepts(rng, n), random_percepts(rng, n)
    action = np.round(rng.uniform(0, 1, (n, A)), 2).astype(np.float32)
    reward = rng.normal(0, 1, n).astype(np.float32) * (rng.uniform(size=n) < 0.5)
    done = rng.uniform(size=n) < terminal
    return Transitions(obs, action, reward.astype(np.float32), next_obs, done)


def step_data(seed=0, n=400) -> Transitions:
    """A small control task with position percepts: a step of ``0.1 (a - 1/2)`` along x,
    reward (and the end) past ``x = 0.8`` with ``a > 1/2`` (the forest tests' task)."""
    rng = np.random.default_rng(seed)
    real = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    action = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    nxt = np.clip(real + 0.1 * (action - 0.5), 0, 1).astype(np.float32)
    reward = ((nxt[:, 0] > 0.8) & (action[:, 0] > 0.5)).astype(np.float32)
    done = reward > 0
    return Transitions(Percepts(real=real), action, reward, Percepts(real=nxt), done)


def with_self_loops(data: Transitions, every: int = 4) -> tuple[Transitions, np.ndarray]:
    """``data`` with every ``every``-th non-terminal interaction made a blocked move: the next
    percept is the percept (its words in another order, its padding elsewhere), reward 0."""
    loop = (np.arange(data.n) % every == 0) & ~data.done
    nxt = Percepts(
        bits=None if data.obs.bits is None else np.where(
            loop[:, None], data.obs.bits[:, ::-1], data.next_obs.bits),
        real=None if data.obs.real is None else np.where(
            loop[:, None], data.obs.real, data.next_obs.real),
    )  # fmt: skip
    reward = np.where(loop, 0.0, data.reward).astype(np.float32)
    return Transitions(data.obs, data.action, reward, nxt, data.done), loop
