"""Baselines beside RLJC: FQI with Extra-Trees (scikit-learn, the optional ``baselines``
extra: ``pip install -e ".[baselines]"``), and neural fitted Q iteration and a batch
actor-critic in JAX and optax (core dependencies)."""

from .extra_trees import ExtraTreesFQI, candidate_actions, fit_extra_trees
from .neural import NeuralQ, fit_actor_critic, fit_neural_fq, samples_needed

__all__ = [
    "ExtraTreesFQI",
    "candidate_actions",
    "fit_extra_trees",
    "NeuralQ",
    "fit_neural_fq",
    "fit_actor_critic",
    "samples_needed",
]
