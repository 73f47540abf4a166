"""Baselines that need libraries outside the engine's dependencies (``pip install -e
".[baselines]"``): FQI with Extra-Trees (scikit-learn)."""

from .extra_trees import ExtraTreesFQI, candidate_actions, fit_extra_trees

__all__ = ["ExtraTreesFQI", "candidate_actions", "fit_extra_trees"]
