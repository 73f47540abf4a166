"""Every learner of the experiments, in one registry: ``LEARNERS[name].fit(data, task)``.

A :class:`Learner` entry holds a learner's fit and what an experiment must know to run it (its
own discrete actions, a closed loop, an optional extra, an extra measurement, the settings that
matter to it); :class:`Task` holds what a fit reads of the experiment that runs it. Every fit
returns an :class:`rljc_jax.QModel`, and the experiments treat the model through that protocol
only. :data:`EXPERIMENTS` lists the learners each command offers (``--learners``), in the order
of its tables. Adding a learner is one entry of :data:`LEARNERS` and its name there.

Two recipes share a name where both commands offer it: ``rljc-forest`` and
``fqi-extra-trees`` fit with the run's :class:`~rljc_jax.experiments.config.TrainConfig`
where the task has one (``rljc compare``, ``rljc train``: ``Task.run``), else with the
``rljc scaling-actions`` settings (``Task.settings``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import rljc_jax as rj
from rljc_jax.experiments.usage import UsageError

__all__ = ["Task", "Learner", "LEARNERS", "EXPERIMENTS", "names", "get", "check_extras",
           "rljc_gate"]  # fmt: skip


@dataclass(frozen=True)
class Task:
    """What a learner's fit reads of the experiment that runs it."""

    config: rj.RLJCConfig
    """The paper tree's config with the run's seed; its ``gamma`` is every learner's."""
    low: Sequence[float]
    """The action box's lower corner."""
    high: Sequence[float]
    """The action box's upper corner."""
    settings: Mapping[str, Any] = field(default_factory=dict)
    """``rljc scaling-actions``' learner settings (``forest_trees``, ``et_iterations``, ...;
    ``action_alpha``: the RLJC learners' action gate)."""
    et_actions: tuple[int, int] = (64, 256)
    """The actions Extra-Trees samples for its FQI max and for its policy."""
    n_actions: int = 0
    """A discrete-action learner's action count (the rows of the experiment's action table)."""
    run: Any = None
    """``rljc compare`` / ``rljc train``: the run's ``TrainConfig`` (the forest's, Extra-Trees'
    and the refinement's recipes); ``None`` for ``rljc scaling-actions``."""
    env: Any = None
    """A closed-loop learner's task: the maze's ``params``, ``sense`` and
    ``transitions(percepts, *moves)`` (``rljc compare``); ``rljc gym``'s ``(model, n, round)
    -> Transitions``, ``n`` interactions with the model's epsilon-greedy policy."""
    percepts: str = "position"
    """What the learner sees (``visual`` or ``position``); also its progress lines' label."""
    budget: int = 0
    """A closed-loop learner's interactions in total."""
    rounds: int = 0
    """A closed-loop learner's refinement rounds (``rljc gym``: of the ``n`` interactions
    given to ``fit``, the first ``n // (rounds + 1)`` are its random ones)."""


Fit = Callable[[rj.Transitions, Task], rj.QModel]
Probe = Callable[[rj.QModel, Any, int], dict]


@dataclass(frozen=True)
class Learner:
    """One learner of the experiments."""

    name: str
    """What users type after ``--learners``."""
    fit: Fit
    """``fit(data, task) -> rj.QModel``."""
    description: str
    """One line for the documentation and ``--help``."""
    discrete_actions: bool = False
    """Fits its own data whose actions are ids into the experiment's action table (the table's
    size in ``Task.n_actions``); the experiment maps its greedy ids through the table."""
    closed_loop: bool = False
    """Collects part of its data with its own policy (``Task.env``, ``budget``, ``rounds``);
    the random data given to ``fit`` is not used."""
    real_percepts: bool = False
    """Takes real percepts only in ``rljc scaling-actions`` (the maze's ``--percepts
    position``)."""
    needs: str | None = None
    """The optional extra it needs (``baselines``: ``pip install -e '.[baselines]'``)."""
    probe: Probe | None = None
    """An extra measurement of the fitted model on sampled states, ``probe(model, states,
    seed) -> dict`` (fields of the run's row; the hypercube family)."""
    joint_trees: Callable[[Any], list] | None = None
    """The joint trees of its model, ``joint_trees(model) -> [rj.Tree, ...]`` (their action
    tests are counted); ``None``: its model is not made of joint trees."""
    settings: tuple[str, ...] = ()
    """The ``TrainConfig`` settings that matter to it (``rljc compare --report`` labels its
    runs with those that differ from the defaults)."""


def rljc_gate(settings: Mapping[str, Any]) -> dict:
    """The RLJC learners' config changes of a run's settings (``action_alpha``; 0: none)."""
    alpha = settings.get("action_alpha", 0.0)
    return {"action_alpha": float(alpha)} if alpha else {}


def _rljc(data: rj.Transitions, task: Task) -> rj.QModel:
    """The paper's tree (``rj.fit``) with the settings' action gate."""
    config = task.config.replace(**rljc_gate(task.settings))
    return rj.fit(data, config, action_low=task.low, action_high=task.high)


def _forest(data: rj.Transitions, task: Task, columns=None) -> rj.QModel:
    """The run's forest recipe (``refine.fit_forest``), else :data:`rljc_jax.FOREST_CONFIG`
    with the task's seed, discount and gate, ``forest_trees`` trees re-grown over
    ``forest_iterations`` FQI iterations (on the action ``columns``: all if None), with the
    settings' ``forest_cuts``, ``forest_self_loops``, ``forest_bootstrap``, ``forest_alpha``
    (the gate's level) and ``forest_min_leaf`` (its smallest class) where given."""
    if task.run is not None:
        from rljc_jax.experiments import refine

        return refine.fit_forest(task.run, data, label=f"{task.percepts} forest")
    s, config = task.settings, task.config
    forest = rj.FOREST_CONFIG.replace(seed=config.seed, gamma=config.gamma, **rljc_gate(s))
    if s.get("forest_alpha") is not None:
        forest = forest.replace(alpha=float(s["forest_alpha"]))
    if s.get("forest_min_leaf") is not None:
        forest = forest.replace(min_leaf_size=int(s["forest_min_leaf"]))
    return rj.fit_forest(data, forest, s["forest_trees"], iterations=s["forest_iterations"],
                         bootstrap=bool(s.get("forest_bootstrap", True)),
                         cuts=s.get("forest_cuts", "best"),
                         self_loops=s.get("forest_self_loops", "bootstrap"),
                         action_low=task.low, action_high=task.high,
                         action_columns=columns)  # fmt: skip


def _screened(data: rj.Transitions, task: Task) -> rj.QModel:
    """The forest on the action components ``rj.screen_actions`` keeps (the paper's tree as
    its pilot)."""
    columns = rj.screen_actions(data, task.config, action_low=task.low,
                                action_high=task.high).columns  # fmt: skip
    return _forest(data, task, columns)


def _bagged(data: rj.Transitions, task: Task) -> rj.QModel:
    """``rj.fit_bagged`` (``forest_trees`` trees) with :data:`rljc_jax.BAGGED_CONFIG`."""
    s, config = task.settings, task.config
    bagged = rj.BAGGED_CONFIG.replace(seed=config.seed, gamma=config.gamma, **rljc_gate(s))
    return rj.fit_bagged(data, bagged, s["forest_trees"], action_low=task.low,
                         action_high=task.high)  # fmt: skip


def _refined(data: rj.Transitions, task: Task) -> rj.QModel:
    """The run's forest on ``budget // (rounds + 1)`` random interactions, refined by
    ``rounds`` closed-loop rounds to ``budget`` in total (``data`` is not used). Without a
    run (``rljc gym``): :func:`_refined_online`."""
    if task.run is None:
        return _refined_online(data, task)
    from rljc_jax.envs import collect_policy
    from rljc_jax.experiments import refine
    from rljc_jax.experiments.data_scaling import closed_loop_of, datasets

    cfg, env, percepts, n, rounds = task.run, task.env, task.percepts, task.budget, task.rounds
    n0 = max(1, n // (rounds + 1))
    data = datasets(cfg, env.params, env.sense, n0, cfg.seed)[percepts]
    forest = refine.fit_forest(cfg, data, label=f"{percepts} refined forest")
    for r in range(1, rounds + 1):
        size = (n - data.n) // (rounds + 1 - r)  # the rounds end at n exactly
        policy, _ = closed_loop_of(forest, percepts, env.sense)
        t = collect_policy(refine.round_key(cfg.seed, r), env.params, policy, size,
                           cfg.round_epsilon)  # fmt: skip
        data = refine.concat_transitions(data, env.transitions(percepts, *t))
        forest = refine.fit_forest(cfg, data, label=f"{percepts} round {r}")
    return forest


def _refined_online(data: rj.Transitions, task: Task) -> rj.QModel:
    """The settings' forest (:func:`_forest`) on the first ``n // (rounds + 1)`` of the
    ``n`` interactions ``data``, refined by ``task.rounds`` rounds to ``n`` in total: round
    ``r`` adds ``task.env(model, size, r)``, interactions collected with the current forest's
    epsilon-greedy policy, and fits the forest again on all of them."""
    from rljc_jax.experiments.refine import concat_transitions

    n, rounds = data.n, task.rounds
    part = data.take(slice(0, max(1, n // (rounds + 1))))
    forest = _forest(part, task)
    for r in range(1, rounds + 1):
        size = (n - part.n) // (rounds + 1 - r)  # the rounds end at n exactly
        part = concat_transitions(part, task.env(forest, size, r))
        forest = _forest(part, task)
    return forest


def _rlvc(data: rj.Transitions, task: Task) -> rj.QModel:
    """``rj.fit_rlvc`` on ``task.n_actions`` discrete actions with the paper's config."""
    return rj.fit_rlvc(data, task.n_actions, task.config)


def _nfq(data: rj.Transitions, task: Task) -> rj.QModel:
    from rljc_jax.baselines import fit_neural_fq

    s = task.settings
    return fit_neural_fq(data, gamma=task.config.gamma, iterations=s["neural_iterations"],
                         n_samples=s["nfq_samples"], action_low=task.low, action_high=task.high,
                         seed=task.config.seed)  # fmt: skip


def _nfq_samples_needed(model: rj.QModel, states, seed: int) -> dict:
    """How many uniform action samples NFQ's max needs at this dimension."""
    from rljc_jax.baselines import NeuralQ, samples_needed

    assert isinstance(model, NeuralQ), type(model).__name__  # the probe of NFQ's entry
    needed, means = samples_needed(model, states, seed=seed)
    return {"samples_needed": needed, "sampled_max": {str(k): v for k, v in means.items()}}


def _nfqca(data: rj.Transitions, task: Task) -> rj.QModel:
    from rljc_jax.baselines import fit_actor_critic

    return fit_actor_critic(data, gamma=task.config.gamma,
                            iterations=task.settings["neural_iterations"], action_low=task.low,
                            action_high=task.high, seed=task.config.seed)  # fmt: skip


def _extra_trees(data: rj.Transitions, task: Task) -> rj.QModel:
    """The run's FQI + Extra-Trees (``refine.fit_extra_trees``), else the settings' trees and
    iterations with ``task.et_actions`` sampled actions."""
    if task.run is not None:
        from rljc_jax.experiments import refine

        return refine.fit_extra_trees(task.run, data)
    from rljc_jax.baselines import fit_extra_trees

    s = task.settings
    return fit_extra_trees(data, gamma=task.config.gamma, iterations=s["et_iterations"],
                           n_trees=s["et_trees"], fqi_actions=task.et_actions[0],
                           policy_actions=task.et_actions[1], action_low=task.low,
                           action_high=task.high, seed=task.config.seed)  # fmt: skip


# the settings every learner depends on (the task, the evaluation, the discount) are the
# report's own; these are the learners'
_ENGINE = ("tau", "alpha", "bonferroni", "min_leaf_size", "max_iterations", "max_leaves",
           "fqi_tol", "fqi_max_iter", "percept_splits", "action_splits",
           "action_alpha")  # fmt: skip
_FOREST = ("forest_growth", "forest_trees", "forest_iterations", "forest_regrow_every",
           "forest_cuts", "forest_targets", "forest_self_loops", "forest_bootstrap",
           "forest_alpha", "forest_min_leaf")  # fmt: skip
_REFINE = ("refine_rounds", "round_epsilon", "final_trees")


def _one_tree(model) -> list:
    return [model.tree]


def _forest_trees(model) -> list:
    return [model.tree(b) for b in range(model.n_trees)]


LEARNERS: dict[str, Learner] = {
    e.name: e
    for e in (
        Learner("rljc", _rljc, "RLJC: the paper's joint tree (rj.fit)", joint_trees=_one_tree),
        Learner("rljc-paper", _rljc, "the paper-faithful RLJC tree (rj.fit)",
                joint_trees=_one_tree, settings=_ENGINE),
        Learner("rljc-forest", _forest, "the RLJC forest (rj.fit_forest)",
                joint_trees=_forest_trees, settings=_FOREST),
        Learner("rljc-forest-screened", _screened,
                "the RLJC forest on the action components rj.screen_actions keeps",
                joint_trees=_forest_trees),
        Learner("rljc-bagged", _bagged, "the bagged fixed-point RLJC forest (rj.fit_bagged)",
                joint_trees=_forest_trees),
        Learner("rljc-forest-refined", _refined,
                "the RLJC forest refined by closed-loop collection rounds", closed_loop=True,
                joint_trees=_forest_trees, settings=_FOREST + _REFINE),
        Learner("rlvc", _rlvc, "RLVC on the task's discrete actions (rj.fit_rlvc)",
                discrete_actions=True, settings=_ENGINE),
        Learner("nfq", _nfq, "neural fitted Q with a sampled max", real_percepts=True,
                probe=_nfq_samples_needed),
        Learner("nfqca", _nfqca, "NFQCA, a batch actor-critic", real_percepts=True),
        Learner("fqi-extra-trees", _extra_trees, "FQI + Extra-Trees", real_percepts=True,
                needs="baselines", settings=("extra_trees_trees", "extra_trees_iterations")),
    )
}  # fmt: skip
"""Every learner of the experiments, by name."""

EXPERIMENTS: dict[str, tuple[str, ...]] = {
    "scaling-actions": ("rljc", "rljc-forest", "rljc-forest-screened", "rljc-bagged", "rlvc",
                        "nfq", "nfqca", "fqi-extra-trees"),
    "compare": ("rljc-paper", "rljc-forest", "rljc-forest-refined", "fqi-extra-trees", "rlvc"),
    "gym": ("rljc", "rljc-bagged", "rljc-forest", "rljc-forest-refined", "fqi-extra-trees", "nfq",
            "nfqca"),
}  # fmt: skip
"""The learners each command offers, in the order of its tables."""

_EXTRAS = {"baselines": ("sklearn", "scikit-learn")}  # an extra: the module it brings


def names(experiment: str) -> tuple[str, ...]:
    """The learners ``experiment`` offers (a key of :data:`EXPERIMENTS`), in its order."""
    return EXPERIMENTS[experiment]


def get(name: str, known: Sequence[str] | None = None) -> Learner:
    """``LEARNERS[name]``; ``ValueError`` naming the known learners (``known``: those of an
    experiment, all by default) if it is not one of them."""
    known = tuple(LEARNERS) if known is None else tuple(known)
    if name not in known or name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}; known {', '.join(known)}")
    return LEARNERS[name]


def check_extras(learners: Sequence[str]) -> None:
    """Refuse (:class:`~rljc_jax.experiments.usage.UsageError`) a learner whose optional extra
    is not installed."""
    for name in learners:
        extra = LEARNERS[name].needs if name in LEARNERS else None
        if extra is None:
            continue
        module, package = _EXTRAS[extra]
        try:
            importlib.import_module(module)
        except ImportError:
            raise UsageError(f"--learners {name} needs {package} (the {extra} extra: "
                             f"pip install -e '.[{extra}]')") from None  # fmt: skip
