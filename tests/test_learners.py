"""The learners' registry: every entry fits a tiny dataset into an ``rj.QModel``, names are
unique, the commands' ``--learners`` choices come from it, and an unknown name is one line."""

from __future__ import annotations

import functools
import types

import pytest

import rljc_jax as rj
from rljc_jax.envs import collect_random, get_maze
from rljc_jax.envs import hypercube as hc
from rljc_jax.experiments import compare, scaling_actions, scaling_cube
from rljc_jax.experiments import learners as L
from rljc_jax.experiments import train as T
from rljc_jax.experiments.config import TrainConfig

pytestmark = pytest.mark.slow  # every learner fits

TINY = {"forest_trees": 2, "forest_iterations": 2, "neural_iterations": 2, "nfq_samples": 4,
        "et_trees": 2, "et_iterations": 2, "action_alpha": 0.0}  # fmt: skip
RUN = TrainConfig(forest_trees=2, forest_iterations=2, forest_regrow_every=1,
                  extra_trees_trees=2, extra_trees_iterations=2)  # fmt: skip


@functools.cache
def _maze_env():
    params = get_maze(RUN.maze)
    sense = T.build_sensor(RUN)[2]
    return types.SimpleNamespace(
        params=params, sense=sense, transitions=lambda p, *moves: T.real_transitions(*moves)
    )


def _compare_fit(entry: L.Learner) -> rj.QModel:
    """``entry`` on 150 maze interactions seen as positions, as ``rljc compare`` fits."""
    env = _maze_env()
    task = L.Task(RUN.rljc_config(), [0.0], [360.0], run=RUN, env=env, percepts="position",
                  budget=150, rounds=1, n_actions=4)  # fmt: skip
    if entry.discrete_actions:
        from rljc_jax.envs import collect_discrete
        from rljc_jax.envs.maze.ground_truth import GRID_HEADINGS

        moves = collect_discrete(T.data_keys(0)[1], env.params, 150, GRID_HEADINGS)
    else:
        moves = collect_random(T.data_keys(0)[0], env.params, 150)
    return entry.fit(T.real_transitions(*moves), task)


def _gym_fit(entry: L.Learner) -> rj.QModel:
    """``entry`` with ``rljc gym``'s settings (the forest's recipe for real percepts: random
    cuts, staying self-loops) on the hypercube's interactions."""
    params = hc.make_cube(2)
    settings = {**TINY, "forest_cuts": "random", "forest_self_loops": "stay"}
    task = L.Task(rj.RLJCConfig(gamma=hc.GAMMA, seed=0), [-1.0] * 2, [1.0] * 2, settings,
                  et_actions=(8, 16))  # fmt: skip
    return entry.fit(scaling_cube.cube_data(params, 150, 0), task)


FITS = {"compare": _compare_fit, "gym": _gym_fit}
# the gym's learners fit as scaling-actions' do, but its forest's recipe: that one only;
# scaling-actions' every entry fits and is checked a QModel in its own end-to-end test
# (tests/test_scaling_actions.py, on the hypercube), so the sizes it needs compile once
CASES = [(x, name) for x, offered in L.EXPERIMENTS.items() for name in offered
         if x == "compare" or (x == "gym" and name == "rljc-forest")]  # fmt: skip


@pytest.mark.parametrize(("experiment", "name"), CASES)
def test_every_entry_fits_a_qmodel(experiment, name):
    entry = L.LEARNERS[name]
    model = FITS[experiment](entry)
    assert isinstance(model, rj.QModel)
    if entry.joint_trees is not None:
        assert len(entry.joint_trees(model)) >= 1


def test_names_are_unique_and_every_experiment_offers_known_learners():
    assert all(name == e.name for name, e in L.LEARNERS.items())
    assert len({e.name for e in L.LEARNERS.values()}) == len(L.LEARNERS)
    offered = [n for names in L.EXPERIMENTS.values() for n in names]
    assert set(offered) == set(L.LEARNERS)  # each entry is offered, each offer an entry
    for names in L.EXPERIMENTS.values():
        assert len(set(names)) == len(names)
    assert all(e.description and e.description.strip() == e.description
               for e in L.LEARNERS.values())  # fmt: skip


def _choices(parser, flag: str) -> tuple:
    (action,) = [a for a in parser._actions if flag in a.option_strings]
    return tuple(action.choices)


def test_cli_choices_come_from_the_registry():
    for family in scaling_actions.FAMILIES:
        p = scaling_actions._parser(family)
        assert _choices(p, "--learners") == L.names("scaling-actions")
    assert _choices(compare.parser(), "--learners") == (*L.names("compare"), "random",
                                                        "reference")  # fmt: skip
    # the report's labels know each compare learner's settings from its entry
    from rljc_jax.experiments import compare_report

    assert compare_report.RELEVANT["rljc-forest"] == L.LEARNERS["rljc-forest"].settings


def test_unknown_learner_is_a_one_line_error_naming_the_known_ones():
    with pytest.raises(ValueError) as e:
        L.get("nope")
    message = str(e.value)
    assert "\n" not in message and "'nope'" in message
    assert all(name in message for name in L.LEARNERS)
    with pytest.raises(ValueError, match="unknown learner 'rljc-paper'") as e:
        L.get("rljc-paper", L.names("scaling-actions"))  # another command's learner
    assert all(name in str(e.value) for name in L.names("scaling-actions"))
    with pytest.raises(ValueError, match="unknown learner 'nope'; known rljc, "):
        scaling_cube.run_learner("nope", 2, 10, 0, {**scaling_cube.DEFAULTS, **TINY})
