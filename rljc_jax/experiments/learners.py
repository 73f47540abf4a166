"""The learners of ``rljc scaling-actions``, fitted the same way on every task family.

``fit_learner`` is the one dispatch from a learner's name to its fit; a family supplies its
discount, action box, the paper tree's config and how many actions Extra-Trees samples.
"""

from __future__ import annotations

import rljc_jax as rj

__all__ = ["RLJC_LEARNERS", "BASELINES", "LEARNERS", "rljc_gate", "fit_learner"]

RLJC_LEARNERS = ("rljc", "rljc-forest", "rljc-forest-screened", "rljc-bagged")
BASELINES = ("nfq", "nfqca", "fqi-extra-trees")
LEARNERS = (*RLJC_LEARNERS, "rlvc", *BASELINES)
"""Every learner of ``rljc scaling-actions``, in the order of its tables."""


def rljc_gate(settings: dict) -> dict:
    """The RLJC learners' config changes of a run's settings (``action_alpha``; 0: none)."""
    alpha = settings.get("action_alpha", 0.0)
    return {"action_alpha": float(alpha)} if alpha else {}


def fit_learner(learner: str, data: rj.Transitions, settings: dict, *, config: rj.RLJCConfig,
                low, high, seed: int, et_actions: tuple[int, int]):  # fmt: skip
    """Fit ``learner`` on ``data``: ``config`` is the paper tree's (its ``gamma`` is every
    learner's), the forest takes :data:`rljc_jax.FOREST_CONFIG` with that ``gamma`` and seed,
    ``rljc-forest-screened`` the same forest on the action components that
    ``rj.screen_actions`` keeps (the paper's tree as its pilot), the bagged forest
    (``rj.fit_bagged``, ``forest_trees`` trees) :data:`rljc_jax.BAGGED_CONFIG`;
    all get the settings' ``action_alpha``. ``et_actions``: the actions Extra-Trees samples
    for its FQI max and for its policy."""
    gate, gamma = rljc_gate(settings), config.gamma
    if learner == "rljc":
        return rj.fit(data, config.replace(seed=seed, **gate), action_low=low, action_high=high)
    if learner in ("rljc-forest", "rljc-forest-screened"):
        columns = None
        if learner == "rljc-forest-screened":  # the paper's tree as the screen's pilot
            columns = rj.screen_actions(data, config.replace(seed=seed), action_low=low,
                                        action_high=high).columns  # fmt: skip
        forest = rj.FOREST_CONFIG.replace(seed=seed, gamma=gamma, **gate)
        return rj.fit_forest(data, forest, settings["forest_trees"],
                             iterations=settings["forest_iterations"], action_low=low,
                             action_high=high, action_columns=columns)  # fmt: skip
    if learner == "rljc-bagged":
        bagged = rj.BAGGED_CONFIG.replace(seed=seed, gamma=gamma, **gate)
        return rj.fit_bagged(data, bagged, settings["forest_trees"], action_low=low,
                             action_high=high)  # fmt: skip
    if learner == "nfq":
        from rljc_jax.baselines import fit_neural_fq

        return fit_neural_fq(data, gamma=gamma, iterations=settings["neural_iterations"],
                             n_samples=settings["nfq_samples"], action_low=low,
                             action_high=high, seed=seed)  # fmt: skip
    if learner == "nfqca":
        from rljc_jax.baselines import fit_actor_critic

        return fit_actor_critic(data, gamma=gamma, iterations=settings["neural_iterations"],
                                action_low=low, action_high=high, seed=seed)  # fmt: skip
    if learner == "fqi-extra-trees":
        from rljc_jax.baselines import fit_extra_trees

        return fit_extra_trees(data, gamma=gamma, iterations=settings["et_iterations"],
                               n_trees=settings["et_trees"], fqi_actions=et_actions[0],
                               policy_actions=et_actions[1], action_low=low, action_high=high,
                               seed=seed)  # fmt: skip
    raise ValueError(f"unknown learner {learner!r}; known {RLJC_LEARNERS + BASELINES}")
