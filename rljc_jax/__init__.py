"""rljc-jax: Reinforcement Learning of Joint Classes (and RLVC) on flat-array trees, in JAX."""

from .bagging import BAGGED_CONFIG, fit_bagged
from .forest_fit import FOREST_CONFIG, fit_forest
from .forest_model import ForestStats, RLJCForest
from .models import RLJCModel, RLVCModel, load
from .qmodel import QModel
from .rljc import fit
from .rlvc import fit_rlvc
from .screen import ActionScreen, screen_actions
from .tree import JointTree
from .types import IterationStats, Percepts, RLJCConfig, Transitions

__all__ = [
    "Percepts",
    "Transitions",
    "RLJCConfig",
    "fit",
    "fit_rlvc",
    "fit_forest",
    "fit_bagged",
    "screen_actions",
    "ActionScreen",
    "BAGGED_CONFIG",
    "FOREST_CONFIG",
    "RLJCForest",
    "ForestStats",
    "load",
    "QModel",
    "RLJCModel",
    "RLVCModel",
    "IterationStats",
    "JointTree",
]
__version__ = "0.1.0"
