"""rljc-jax: Reinforcement Learning of Joint Classes (and RLVC) on flat-array trees, in JAX."""

from .rljc import IterationStats, RLJCModel, fit, load
from .rlvc import RLVCModel, fit_rlvc
from .tree import JointTree
from .types import Percepts, RLJCConfig, Transitions

__all__ = [
    "Percepts",
    "Transitions",
    "RLJCConfig",
    "fit",
    "fit_rlvc",
    "load",
    "RLJCModel",
    "RLVCModel",
    "IterationStats",
    "JointTree",
]
__version__ = "0.1.0"
