"""Compiling ahead (``rljc_jax.ahead``): the later call finds its kernel compiled, results do
not change, and nothing in the background can fail a fit."""

import logging
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rljc_jax as rj
from rljc_jax import ahead
from rljc_jax.cache import release_compiled


class _Compiles(logging.Handler):
    """Counts XLA compilations per thread (``jax_log_compiles``)."""

    def __init__(self):
        super().__init__()
        self.main, self.background = [], []

    def emit(self, record):
        message = record.getMessage()
        if message.startswith("Finished XLA compilation of jit("):
            name = message.split("jit(")[1].split(")")[0]
            is_main = threading.current_thread() is threading.main_thread()
            (self.main if is_main else self.background).append(name)


@pytest.fixture
def compiles():
    handler, logger = _Compiles(), logging.getLogger("jax")
    level, propagate = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False
    jax.config.update("jax_log_compiles", True)
    try:
        yield handler
    finally:
        jax.config.update("jax_log_compiles", False)
        logger.removeHandler(handler)
        logger.setLevel(level)
        logger.propagate = propagate


def _kernel():
    @jax.jit
    def ahead_probe(x, y):
        return jnp.sort(x * y)[::-1] + jnp.cumsum(x)

    return ahead_probe


def test_the_later_call_finds_its_kernel_compiled(compiles, monkeypatch):
    monkeypatch.setenv(ahead.ENV, "1")
    f = _kernel()
    x = jnp.arange(1000, dtype=jnp.float32)  # a jit output: uncommitted
    y = jax.device_put(np.float32(2.0), jax.devices()[0])  # committed: placed explicitly
    future = ahead.compile_ahead(f, jax.ShapeDtypeStruct(x.shape, x.dtype), y)
    assert future is not None
    future.result()
    assert ahead.compile_ahead(f, x, y) is None  # once per signature
    assert "ahead_probe" in compiles.background
    np.testing.assert_allclose(f(x, y), jnp.sort(2 * x)[::-1] + jnp.cumsum(x))
    assert "ahead_probe" not in compiles.main


def test_a_mismatched_or_failing_signature_changes_nothing(compiles, monkeypatch):
    monkeypatch.setenv(ahead.ENV, "1")
    f = _kernel()
    ahead.compile_ahead(f, jax.ShapeDtypeStruct((3, 2), jnp.float32), 1.0).result()  # ok
    ahead.compile_ahead(f, jax.ShapeDtypeStruct((3,), jnp.int32), "no").result()  # fails
    x = jnp.ones(7, jnp.float32)
    np.testing.assert_allclose(f(x, 3.0), 3.0 + jnp.cumsum(x))
    assert compiles.main.count("ahead_probe") == 1  # this shape compiled at its call


def test_off_switch(monkeypatch):
    monkeypatch.setenv(ahead.ENV, "0")
    assert not ahead.enabled()
    assert ahead.compile_ahead(_kernel(), jnp.ones(3), 1.0) is None


def test_a_fit_compiles_its_search_and_refinement_ahead_with_the_same_result(compiles, monkeypatch):
    rng = np.random.default_rng(0)
    n = 600  # visual words and real percepts: the BIT pass, threshold columns and actions
    action = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    bits = rng.integers(-1, 20, (n, 5)).astype(np.int32)
    reward = ((action[:, 0] < 0.4) + (bits == 3).any(1)).astype(np.float32)
    obs = rj.Percepts(bits=bits, real=rng.uniform(size=(n, 2)).astype(np.float32))
    data = rj.Transitions(obs, action, reward, obs, rng.uniform(size=n) < 0.5)
    config = rj.RLJCConfig(seed=3)
    box = dict(action_low=[0.0], action_high=[1.0])
    monkeypatch.setenv(ahead.ENV, "0")
    release_compiled()
    plain = rj.fit(data, config, **box)
    monkeypatch.setenv(ahead.ENV, "1")
    release_compiled()
    compiles.main.clear()
    early = rj.fit(data, config, **box)
    ahead.wait()
    assert plain.tree.n_leaves >= 3  # an action test and a word test
    np.testing.assert_array_equal(early.values, plain.values)
    np.testing.assert_array_equal(early.tree.threshold, plain.tree.threshold)
    for name in ("_bit_pass_jit", "choose_splits", "_refine_step"):  # ahead, and only there
        assert name in compiles.background and name not in compiles.main


def test_rlvc_compiles_its_search_and_refinement_ahead_with_the_same_result(compiles, monkeypatch):
    rng = np.random.default_rng(1)
    n = 800
    bits = rng.integers(-1, 20, (n, 5)).astype(np.int32)
    action = rng.integers(0, 3, n).astype(np.int32)
    obs = rj.Percepts(bits=bits, real=rng.uniform(size=(n, 2)).astype(np.float32))
    reward = ((action == 1) + (bits == 3).any(1)).astype(np.float32)
    data = rj.Transitions(obs, action, reward, obs, rng.uniform(size=n) < 0.5)
    monkeypatch.setenv(ahead.ENV, "0")
    release_compiled()
    plain = rj.fit_rlvc(data, 3)
    monkeypatch.setenv(ahead.ENV, "1")
    release_compiled()
    compiles.main.clear()
    early = rj.fit_rlvc(data, 3)
    ahead.wait()
    assert plain.tree.n_leaves >= 2
    np.testing.assert_array_equal(early.values, plain.values)
    for name in ("_bit_pass_jit", "choose_splits", "_refine_step"):
        assert name in compiles.background and name not in compiles.main
