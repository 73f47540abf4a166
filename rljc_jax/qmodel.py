"""``QModel``: what every learned model of the library offers, whatever learnt it.

:func:`rljc_jax.fit` (:class:`~rljc_jax.models.RLJCModel`), :func:`rljc_jax.fit_rlvc`
(:class:`~rljc_jax.models.RLVCModel`), :func:`rljc_jax.fit_forest` and
:func:`rljc_jax.fit_bagged` (:class:`~rljc_jax.forest_model.RLJCForest`) and the baselines
(``rljc_jax.baselines``: FQI + Extra-Trees, NFQ, NFQCA) all return one. Code that evaluates,
plots or compares models takes a ``QModel`` and never asks which learner made it::

    def greedy_return(model: rj.QModel, obs: rj.Percepts) -> float:
        return float(model.value(obs).mean())

The host methods take :class:`~rljc_jax.types.Percepts` and return NumPy arrays; the ``_fn``
methods return pure functions of the percepts' arrays, to ``jit`` or ``vmap`` inside a
simulation loop (a visual percept's ``bits`` may be its id rows ``int32[n, k]`` or its word
bitmap ``uint32[n, W]``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .types import Percepts

__all__ = ["QModel", "PerceptFn"]

PerceptFn = Callable[[Any, Any], Any]
"""A pure function ``(bits, real) -> array`` of a batch of percepts (either may be ``None``)."""


@runtime_checkable
class QModel(Protocol):
    """A learned action-value function and its greedy policy."""

    def q(self, obs: Percepts, action: Any) -> np.ndarray:
        """``float32[n]``: ``Q(s, a)`` of each percept and action (an action id for RLVC)."""
        ...

    def value(self, obs: Percepts) -> np.ndarray:
        """``float32[n]``: ``V(s) = max_a Q(s, a)`` of each percept."""
        ...

    def act(self, obs: Percepts) -> np.ndarray:
        """The greedy action of each percept: ``float32[n, a]`` (``int32[n]`` for RLVC)."""
        ...

    def value_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) -> float32[n]``: :meth:`value` on arrays."""
        ...

    def policy_fn(self) -> PerceptFn:
        """A pure, jittable ``(bits, real) ->`` the greedy actions: :meth:`act` on arrays."""
        ...

    def save(self, path: Any) -> None:
        """Write the model to ``path``; :func:`rljc_jax.load` reads it back."""
        ...

    @property
    def n_leaves(self) -> int:
        """The model's size: leaves of its trees (a network's parameters)."""
        ...

    @property
    def nbytes(self) -> int:
        """Bytes of the model's arrays that its answers read."""
        ...
