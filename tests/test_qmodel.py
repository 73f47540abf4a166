"""``rj.QModel``: every learner's model offers the one interface (q, value, act, value_fn,
policy_fn, save), and what it saves, ``rj.load`` reads back to the same answers."""

from __future__ import annotations

import inspect
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rljc_jax as rj
from rljc_jax.baselines import fit_actor_critic, fit_neural_fq


def _chain(n=400, seed=0) -> rj.Transitions:
    """x < 0.5: a > 0.5 moves to 0.75; x >= 0.5: a > 0.5 exits with reward 1."""
    rng = np.random.default_rng(seed)
    x = rng.random(n).astype(np.float32)
    a = rng.random(n).astype(np.float32)
    right, high = a > 0.5, x >= 0.5
    nx = np.where(~high & right, 0.75, x).astype(np.float32)
    done = high & right
    return rj.Transitions(rj.Percepts(real=x[:, None]), a[:, None], done.astype(np.float32),
                          rj.Percepts(real=nx[:, None]), done)  # fmt: skip


def _discrete(data: rj.Transitions) -> rj.Transitions:
    act = (data.action[:, 0] > 0.5).astype(np.int32)
    return rj.Transitions(data.obs, act, data.reward, data.next_obs, data.done)


BOX = dict(action_low=[0.0], action_high=[1.0])
CONF = rj.RLJCConfig(max_iterations=4, max_leaves=64)


def _learners():
    """Every learner's fit on the chain: name -> () -> model."""
    data = _chain()
    out = {
        "rljc": lambda: rj.fit(data, CONF, **BOX),
        "rlvc": lambda: rj.fit_rlvc(_discrete(data), 2, CONF),
        "forest": lambda: rj.fit_forest(data, None, 2, iterations=3, **BOX),
        "bagged": lambda: rj.fit_bagged(data, CONF, 2, **BOX),
        "nfq": lambda: fit_neural_fq(
            data, iterations=2, epochs=2, n_samples=8, policy_samples=16, **BOX
        ),  # fmt: skip
        "nfqca": lambda: fit_actor_critic(data, iterations=2, epochs=2, actor_steps=20, **BOX),
    }
    try:
        import sklearn  # noqa: F401

        from rljc_jax.baselines import fit_extra_trees

        out["fqi-extra-trees"] = lambda: fit_extra_trees(data, iterations=2, n_trees=4,
                                                         n_jobs=1, **BOX)  # fmt: skip
    except ImportError:  # pragma: no cover - the baselines extra
        pass
    return out


LEARNERS = _learners()


@pytest.fixture(scope="module")
def models():
    return {name: fit() for name, fit in LEARNERS.items()}


def test_the_protocol_names_six_methods_and_the_size():
    names = {n for n, v in vars(rj.QModel).items() if inspect.isfunction(v) and n[0] != "_"}
    assert names == {"q", "value", "act", "value_fn", "policy_fn", "save"}
    sizes = {n for n, v in vars(rj.QModel).items() if isinstance(v, property)}
    assert sizes == {"n_leaves", "nbytes"}


@pytest.mark.parametrize("name", LEARNERS)
def test_every_model_is_a_qmodel_and_round_trips(name, models, tmp_path):
    model = models[name]
    assert isinstance(model, rj.QModel), type(model).__name__
    assert model.n_leaves >= 1 and model.nbytes >= 4 * model.n_leaves // 2
    obs = rj.Percepts(real=np.array([[0.1], [0.3], [0.6], [0.9]], np.float32))
    v = model.value(obs)
    assert v.shape == (4,) and np.all(np.isfinite(v))
    act = model.act(obs)
    np.testing.assert_allclose(np.asarray(jax.jit(model.value_fn())(None, jnp.asarray(obs.real))),
                               v, rtol=1e-5, atol=1e-6)  # fmt: skip
    np.testing.assert_array_equal(
        np.asarray(jax.jit(model.policy_fn())(None, jnp.asarray(obs.real))), act
    )
    path = tmp_path / f"{name}.npz"
    model.save(path)
    back = rj.load(path)
    assert type(back).__name__ == type(model).__name__ and isinstance(back, rj.QModel)
    np.testing.assert_allclose(back.value(obs), v, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(back.act(obs), act)
    np.testing.assert_allclose(back.q(obs, act), model.q(obs, act), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", [n for n in LEARNERS if n in ("nfq", "nfqca", "fqi-extra-trees")])
def test_a_baseline_file_is_byte_identical_under_its_seed(name, models, tmp_path):
    models[name].save(tmp_path / "a.npz")
    LEARNERS[name]().save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_load_reads_a_baseline_file_without_importing_the_baselines(models, tmp_path):
    models["nfq"].save(tmp_path / "nfq.npz")
    code = ("import sys, rljc_jax as rj; m = rj.load(sys.argv[1]); "
            "print(type(m).__name__, 'rljc_jax.baselines.neural' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "nfq.npz")],
                         capture_output=True, text=True, check=True)  # fmt: skip
    assert out.stdout.split() == ["NeuralQ", "True"]
