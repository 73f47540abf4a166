"""Neural fitted Q iteration and a batch actor-critic, in JAX and optax (the baselines of
``rljc scaling-actions``).

Both learn from a database of real percepts (``Percepts.real``) and box-bounded continuous
actions; the network input is the percept beside the action rescaled to ``[-1, 1]``.

- :func:`fit_neural_fq` (NFQ, Riedmiller 2005, with continuous actions): an MLP ``Q(s, a)``
  refitted by Adam on the targets ``r + gamma (1 - done) max_a' Q_prev(s', a')`` of every
  iteration (warm-started from the previous network); the max is taken over ``n_samples``
  actions drawn uniformly from the box, fresh at every iteration, and over ``policy_samples``
  fixed ones for the policy.
- :func:`fit_actor_critic` (NFQCA, Hafner and Riedmiller 2011; offline DDPG): the critic's
  targets use the actor, ``r + gamma (1 - done) Q_prev(s', mu_prev(s'))``, and the actor
  ``mu(s) = box(tanh(.))`` is trained by Adam to maximize ``Q(s, mu(s))`` after each critic fit.

Everything of one iteration (targets, every minibatch step) is one jitted ``lax.scan``; the
Python loop runs over FQI iterations only. ``RLJCConfig.seed``-style determinism: ``seed``
drives the initialization, the minibatch order and the sampled actions.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpy.typing import ArrayLike

from .. import _prep
from ..models import load_npz, register_format, save_npz
from ..qmodel import PerceptFn
from ..types import PathLike, Percepts, Transitions, validate_percepts, validate_transitions

__all__ = ["NeuralQ", "fit_neural_fq", "fit_actor_critic", "samples_needed", "init_mlp", "mlp"]


def init_mlp(key, sizes) -> list:
    """``[(W, b), ...]`` of an MLP with layer sizes ``sizes`` (He-uniform weights)."""
    params = []
    keys = jax.random.split(key, len(sizes) - 1)
    for k, m, n in zip(keys, sizes[:-1], sizes[1:], strict=True):
        lim = jnp.sqrt(6.0 / m)
        params.append((jax.random.uniform(k, (m, n), jnp.float32, -lim, lim),
                       jnp.zeros((n,), jnp.float32)))  # fmt: skip
    return params


def mlp(params, x):
    """ReLU hidden layers, linear output: ``float32[n, in] -> float32[n, out]``."""
    for w, b in params[:-1]:
        x = jax.nn.relu(x @ w + b[None, :])
    w, b = params[-1]
    return x @ w + b[None, :]


def _q(params, s, a_unit):
    return mlp(params, jnp.concatenate([s, a_unit], axis=-1))[..., 0]


def _to_unit(a, low, high):
    """``float32[n, a]`` actions of the box ``low, high float32[a]`` to ``[-1, 1]``."""
    low, high = low[None, :], high[None, :]
    return 2.0 * (a - low) / jnp.where(high > low, high - low, 1.0) - 1.0


def _from_unit(u, low, high):
    low, high = low[None, :], high[None, :]
    return low + 0.5 * (u + 1.0) * (high - low)


def _max_sampled(params, s, cand_unit):
    """``(max, argmax)`` of ``Q(s_i, c)`` over candidates ``cand_unit float32[K, a]``."""
    n, k = s.shape[0], cand_unit.shape[0]
    q = _q(params, jnp.repeat(s, k, axis=0), jnp.tile(cand_unit, (n, 1))).reshape(n, k)
    return jnp.max(q, axis=1), jnp.argmax(q, axis=1)


def _minibatches(key, n: int, batch: int, epochs: int):
    """``int32[epochs * (n // batch), batch]``: a permutation of the samples per epoch."""
    steps = max(1, n // batch)
    perms = jax.vmap(lambda k: jax.random.permutation(k, n)[: steps * batch])(
        jax.random.split(key, epochs)
    )
    return perms.reshape(epochs * steps, min(batch, n))


@partial(jax.jit, static_argnames=("optimizer", "epochs", "batch"))
def _fit_critic(params, opt_state, s, a_unit, y, key, *, optimizer, epochs: int, batch: int):
    """Adam on the squared error to the targets ``y`` (one scan over every minibatch)."""

    def loss(p, idx):
        return jnp.mean((_q(p, s[idx], a_unit[idx]) - y[idx]) ** 2)

    def step(carry, idx):
        p, o = carry
        value, grads = jax.value_and_grad(loss)(p, idx)
        updates, o = optimizer.update(grads, o, p)
        return (optax.apply_updates(p, updates), o), value

    (params, opt_state), losses = jax.lax.scan(
        step, (params, opt_state), _minibatches(key, s.shape[0], batch, epochs)
    )
    return params, opt_state, losses[-1]


@dataclass
class NeuralQ:
    """An MLP ``Q(s, a)`` (and, for the actor-critic, an actor ``mu(s)``)."""

    params: list  # the critic's [(W, b), ...]
    actions: np.ndarray  # float32[K, a]: the policy's candidate actions (unit box)
    action_low: np.ndarray
    action_high: np.ndarray
    real_dim: int
    actor: list | None = None  # the actor's [(W, b), ...] (fit_actor_critic)
    history: list = field(default_factory=list)

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def n_parameters(self) -> int:
        nets = [self.params] + ([self.actor] if self.actor is not None else [])
        return int(sum(w.size + b.size for net in nets for w, b in net))

    @property
    def nbytes(self) -> int:
        return 4 * self.n_parameters

    @property
    def n_leaves(self) -> int:  # the size column of the comparisons: parameters here
        return self.n_parameters

    def _real(self, obs: Percepts):
        p = validate_percepts(obs, "obs")
        if p.real is None or p.real.shape[1] != self.real_dim:
            raise ValueError(f"obs.real must have {self.real_dim} components")
        return jnp.asarray(p.real, jnp.float32), p.n

    def q(self, obs: Percepts, action: ArrayLike) -> np.ndarray:
        s, n = self._real(obs)
        a = _prep.query_action(action, n, self.action_dim)
        low, high = jnp.asarray(self.action_low), jnp.asarray(self.action_high)
        return np.asarray(_q(self.params, s, _to_unit(jnp.asarray(a), low, high)))

    def value(self, obs: Percepts) -> np.ndarray:
        s, _ = self._real(obs)
        return np.asarray(self.value_fn()(None, s))

    def act(self, obs: Percepts) -> np.ndarray:
        s, _ = self._real(obs)
        return np.asarray(self.policy_fn()(None, s))

    def value_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> float32[n]``: the sampled max (or Q at the
        actor's action)."""
        params, cand, actor = self.params, jnp.asarray(self.actions), self.actor

        def value(bits, real):
            if actor is not None:
                return _q(params, real, jnp.tanh(mlp(actor, real)))
            return _max_sampled(params, real, cand)[0]

        return value

    def policy_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> float32[n, a]`` greedy (or actor) policy."""
        params, cand, actor = self.params, jnp.asarray(self.actions), self.actor
        low, high = jnp.asarray(self.action_low), jnp.asarray(self.action_high)

        def policy(bits, real):
            if actor is not None:
                return _from_unit(jnp.tanh(mlp(actor, real)), low, high)
            return _from_unit(cand[_max_sampled(params, real, cand)[1]], low, high)

        return policy

    def save(self, path: PathLike) -> None:
        """Write the networks to ``path`` (``.npz``; exact round trip with ``rljc_jax.load``)."""
        arrays = {"actions": self.actions, "action_low": self.action_low,
                  "action_high": self.action_high}  # fmt: skip
        nets = {"critic": self.params, "actor": self.actor or []}
        for net, layers in nets.items():
            for i, (w, b) in enumerate(layers):
                arrays[f"{net}_{i}_w"], arrays[f"{net}_{i}_b"] = np.asarray(w), np.asarray(b)
        meta = {
            "format": NEURAL_FORMAT,
            "version": 1,
            "real_dim": self.real_dim,
            "layers": {net: len(layers) for net, layers in nets.items()},
            "has_actor": self.actor is not None,
            "history": [{k: v for k, v in h.items() if k != "seconds"} for h in self.history],
        }
        save_npz(path, arrays, meta)


NEURAL_FORMAT = "rljc_jax.NeuralQ"


def _load(path) -> NeuralQ:
    arrays, meta = load_npz(path, NEURAL_FORMAT)
    try:
        nets = {net: [(jnp.asarray(arrays[f"{net}_{i}_w"]), jnp.asarray(arrays[f"{net}_{i}_b"]))
                      for i in range(int(n))] for net, n in meta["layers"].items()}  # fmt: skip
        return NeuralQ(nets["critic"], arrays["actions"], arrays["action_low"],
                       arrays["action_high"], int(meta["real_dim"]),
                       actor=nets["actor"] if meta["has_actor"] else None,
                       history=list(meta["history"]))  # fmt: skip
    except (KeyError, TypeError, ValueError, AttributeError):
        raise ValueError(f"{path}: not a readable NeuralQ file (corrupt metadata)") from None


register_format(NEURAL_FORMAT, _load)


def _prepare(data, action_low, action_high, gamma, hidden, **counts):
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    for name, v in counts.items():
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an int >= 1, got {v!r}")
    if not hidden or any(int(h) < 1 for h in hidden):
        raise ValueError(f"hidden must be positive layer sizes, got {hidden!r}")
    host = validate_transitions(data)
    if host.obs.real is None:
        raise ValueError("the neural learners take real percepts (obs.real), got none")
    low, high = _prep.check_action_bounds(host.action, action_low, action_high)
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    s = jnp.asarray(host.obs.real, jnp.float32)
    s2 = jnp.asarray(host.next_obs.real, jnp.float32)
    a_unit = _to_unit(jnp.asarray(host.action), jnp.asarray(low), jnp.asarray(high))
    r = jnp.asarray(host.reward, jnp.float32)
    cont = jnp.float32(gamma) * (1.0 - jnp.asarray(host.done, jnp.float32))
    return low, high, s, s2, a_unit, r, cont


def fit_neural_fq(
    data: Transitions,
    *,
    gamma: float = 0.9,
    iterations: int = 30,
    hidden: Sequence[int] = (64, 64),
    epochs: int = 10,
    batch: int = 256,
    learning_rate: float = 1e-3,
    n_samples: int = 64,
    policy_samples: int = 256,
    action_low: ArrayLike | None = None,
    action_high: ArrayLike | None = None,
    seed: int = 0,
    verbose: bool = False,
) -> NeuralQ:
    """Neural fitted Q iteration (module docstring). Returns a :class:`NeuralQ`."""
    low, high, s, s2, a_unit, r, cont = _prepare(
        data, action_low, action_high, gamma, hidden, iterations=iterations, epochs=epochs,
        batch=batch, n_samples=n_samples, policy_samples=policy_samples,
    )  # fmt: skip
    a_dim = a_unit.shape[1]
    key, k_init = jax.random.split(jax.random.PRNGKey(seed))
    params = init_mlp(k_init, (s.shape[1] + a_dim, *map(int, hidden), 1))
    optimizer = optax.adam(learning_rate)
    opt_state = optimizer.init(params)
    max_next = jax.jit(_max_sampled)
    history, y = [], r
    for k in range(int(iterations)):
        t0 = time.perf_counter()
        key, k_cand, k_fit = jax.random.split(key, 3)
        if k > 0:
            cand = jax.random.uniform(k_cand, (int(n_samples), a_dim), jnp.float32, -1.0, 1.0)
            y = r + cont * max_next(params, s2, cand)[0]
        params, opt_state, loss = _fit_critic(params, opt_state, s, a_unit, y, k_fit,
                                              optimizer=optimizer, epochs=int(epochs),
                                              batch=int(batch))  # fmt: skip
        history.append({"iteration": k, "loss": float(loss), "seconds": time.perf_counter() - t0})
        if verbose:
            print(f"NFQ iter {k:3d} | loss {float(loss):.4g} | {history[-1]['seconds']:.2f} s",
                  flush=True)  # fmt: skip
    cand = jax.random.uniform(key, (int(policy_samples), a_dim), jnp.float32, -1.0, 1.0)
    return NeuralQ(params, np.asarray(cand), low, high, int(s.shape[1]), history=history)


@partial(jax.jit, static_argnames=("optimizer", "steps", "batch"))
def _fit_actor(actor, opt_state, critic, s, key, *, optimizer, steps: int, batch: int):
    """Adam on ``-mean Q(s, mu(s))`` over random minibatches of percepts."""

    def loss(p, idx):
        return -jnp.mean(_q(critic, s[idx], jnp.tanh(mlp(p, s[idx]))))

    def step(carry, k):
        p, o = carry
        idx = jax.random.randint(k, (batch,), 0, s.shape[0])
        value, grads = jax.value_and_grad(loss)(p, idx)
        updates, o = optimizer.update(grads, o, p)
        return (optax.apply_updates(p, updates), o), value

    (actor, opt_state), _ = jax.lax.scan(step, (actor, opt_state), jax.random.split(key, steps))
    return actor, opt_state


def fit_actor_critic(
    data: Transitions,
    *,
    gamma: float = 0.9,
    iterations: int = 30,
    hidden: Sequence[int] = (64, 64),
    epochs: int = 10,
    batch: int = 256,
    learning_rate: float = 1e-3,
    actor_steps: int = 200,
    action_low: ArrayLike | None = None,
    action_high: ArrayLike | None = None,
    seed: int = 0,
    verbose: bool = False,
) -> NeuralQ:
    """NFQCA / offline DDPG from the batch (module docstring). Returns a :class:`NeuralQ`
    whose policy is the actor."""
    low, high, s, s2, a_unit, r, cont = _prepare(
        data, action_low, action_high, gamma, hidden, iterations=iterations, epochs=epochs,
        batch=batch, actor_steps=actor_steps,
    )  # fmt: skip
    a_dim = a_unit.shape[1]
    key, k_c, k_a = jax.random.split(jax.random.PRNGKey(seed), 3)
    critic = init_mlp(k_c, (s.shape[1] + a_dim, *map(int, hidden), 1))
    actor = init_mlp(k_a, (s.shape[1], *map(int, hidden), a_dim))
    c_opt, a_opt = optax.adam(learning_rate), optax.adam(learning_rate)
    c_state, a_state = c_opt.init(critic), a_opt.init(actor)
    target = jax.jit(lambda c, a, s2: _q(c, s2, jnp.tanh(mlp(a, s2))))
    history, y = [], r
    for k in range(int(iterations)):
        t0 = time.perf_counter()
        key, k_fit, k_act = jax.random.split(key, 3)
        if k > 0:
            y = r + cont * target(critic, actor, s2)
        critic, c_state, loss = _fit_critic(critic, c_state, s, a_unit, y, k_fit,
                                            optimizer=c_opt, epochs=int(epochs),
                                            batch=int(batch))  # fmt: skip
        actor, a_state = _fit_actor(actor, a_state, critic, s, k_act, optimizer=a_opt,
                                    steps=int(actor_steps), batch=int(batch))  # fmt: skip
        history.append({"iteration": k, "loss": float(loss), "seconds": time.perf_counter() - t0})
        if verbose:
            print(f"NFQCA iter {k:3d} | critic loss {float(loss):.4g} | "
                  f"{history[-1]['seconds']:.2f} s", flush=True)  # fmt: skip
    return NeuralQ(critic, np.zeros((1, a_dim), np.float32), low, high, int(s.shape[1]),
                   actor=actor, history=history)  # fmt: skip


def samples_needed(
    model: NeuralQ,
    states: ArrayLike,
    counts: Sequence[int] = (4, 16, 64, 256, 1024, 4096),
    tol: float = 0.01,
    seed: int = 0,
) -> tuple[int, dict]:
    """How many uniform action samples the sampled max of ``model`` needs: the mean over
    ``states float32[m, s]`` of ``max_k Q(s, a_k)`` for each count ``k`` of uniform samples in
    the action box (nested: the first ``k`` of one draw, so the means never decrease), and the
    smallest count within ``tol`` (relative) of the best mean found.
    Returns ``(needed, {k: mean max})``."""
    s = jnp.asarray(states, jnp.float32)
    counts = sorted(int(k) for k in counts)
    draw = jax.random.uniform(jax.random.PRNGKey(seed), (counts[-1], model.action_dim),
                              jnp.float32, -1.0, 1.0)  # fmt: skip

    def mean_max(cand):  # one state at a time: [K] Q values, not [m * K]
        return jnp.mean(
            jax.lax.map(lambda row: _max_sampled(model.params, row[None], cand)[0][0], s)
        )

    means = {k: float(mean_max(draw[:k])) for k in counts}
    best = max(means.values())
    needed = min(k for k, v in means.items() if best - v <= tol * abs(best))
    return needed, means
