"""``rljc scaling-actions`` end to end on a tiny budget: every learner of the hypercube and of
the maze with more to control, the rows, the exponents, the plot, resume and the CLI."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

import rljc_jax as rj
from rljc_jax.cli import main as cli
from rljc_jax.envs.maze import collect_discrete, collect_discrete_actions, get_maze
from rljc_jax.experiments import learners as L
from rljc_jax.experiments import scaling_actions, scaling_cube, scaling_maze

pytestmark = pytest.mark.slow  # an experiment

TINY = {"forest_trees": 2, "forest_iterations": 2, "neural_iterations": 2, "et_trees": 3,
        "et_iterations": 2, "n_eval_starts": 50, "horizon": 20}  # fmt: skip


def test_cube_every_learner_runs_and_resume_skips_finished_runs(tmp_path, capsys, monkeypatch):
    """Every learner of the family through the registry: each fits an ``rj.QModel`` (the
    registry's check for these entries, tests/test_learners.py), scored and sized."""
    models, get = {}, L.get

    def spy(name, known=None):  # the registry's entry, its fitted model kept
        entry = get(name, known)

        def fit(data, task):
            models[name] = model = entry.fit(data, task)
            return model

        return dataclasses.replace(entry, fit=fit)

    monkeypatch.setattr(L, "get", spy)
    out = tmp_path / "cube"
    rows = scaling_actions.run("cube", [2], 400, seeds=[0], out=out, settings=TINY)
    assert [(r["learner"], r["d"]) for r in rows] == [(x, 2) for x in scaling_cube.LEARNERS]
    assert list(models) == list(scaling_cube.LEARNERS)
    for name, model in models.items():
        assert isinstance(model, rj.QModel), name
        if L.LEARNERS[name].joint_trees is not None:
            assert len(L.LEARNERS[name].joint_trees(model)) >= 1, name
    for r in rows:
        assert 0.0 <= r["success_rate"] <= 1.0 and r["size"] >= 1 and r["fit_seconds"] >= 0
        assert r["peak_rss_mb"] > 0
        if r["learner"] in ("rljc", "rljc-forest", "rljc-forest-screened", "rljc-bagged"):
            assert len(r["action_tests_per_component"]) == r["d"]
        assert (r["action_columns"] is None) == (r["learner"] != "rljc-forest-screened")
        if L.LEARNERS[r["learner"]].probe is not None:  # NFQ's sample count
            assert r["samples_needed"] >= 1
    rlvc = [r for r in rows if r["learner"] == "rlvc" and r["d"] == 2][0]
    assert rlvc["bytes"] > 0
    assert (out / "scaling.png").read_bytes()[:4] == b"\x89PNG"
    saved = json.loads((out / "results.json").read_text())
    assert len(saved["runs"]) == len(rows) and saved["settings"]["family"] == "cube"
    capsys.readouterr()
    again = scaling_actions.run("cube", [2], 400, seeds=[0], out=out, settings=TINY, resume=True)
    assert again == rows and "score" not in capsys.readouterr().out  # nothing refitted
    with pytest.raises(ValueError, match="other settings"):
        scaling_actions.run("cube", [2], 400, seeds=[0], out=out,
                            settings={**TINY, "horizon": 21}, resume=True)  # fmt: skip
    # a file written before a setting existed: the setting had its default
    saved["settings"].pop("action_alpha")
    (out / "results.json").write_text(json.dumps(saved))
    assert scaling_actions.run("cube", [2], 400, seeds=[0], out=out, settings=TINY,
                               resume=True) == rows  # fmt: skip
    with pytest.raises(ValueError, match="other settings"):
        scaling_actions.run("cube", [2], 400, seeds=[0], out=out,
                            settings={**TINY, "action_alpha": 0.01}, resume=True)  # fmt: skip


@pytest.mark.optimized  # compute-bound (tests/conftest.py)
def test_maze_family_counts_action_tests_on_the_ignored_components(tmp_path):
    out = tmp_path / "maze"
    rows = scaling_actions.run("maze", [3], 600, seeds=[0], learners=["rljc"], out=out,
                               settings={**TINY, "percepts": "position", "n_eval_starts": 20,
                                         "horizon": 10})  # fmt: skip
    for r in rows:
        per = r["action_tests_per_component"]
        assert len(per) == 3 and r["d"] == 3
        assert r["ignored_fraction"] == (per[2] / sum(per) if sum(per) else None)
        assert np.isfinite(r["normalized_score"]) and r["ignored_sensitivity"] >= 0
    with pytest.raises(ValueError, match="real percepts"):
        scaling_maze.run_learner("nfq", 2, 200, 0, {**scaling_maze.DEFAULTS, **TINY})


def test_maze_rlvc_acts_from_its_discrete_table():
    """RLVC on the maze family: every combination of 4 headings, 2 lengths and 2 levels per
    ignored component; at a = 1 its data is ``rljc train``'s RLVC data; its greedy actions
    are rows of the table."""
    assert [len(scaling_maze.rlvc_actions(a)) for a in (1, 2, 3, 4, 6, 8)] == [4, 8, 16, 32,
                                                                              128, 512]  # fmt: skip
    table = scaling_maze.rlvc_actions(3)
    assert table.shape == (16, 3) and len({tuple(r) for r in table}) == 16
    params = get_maze("paper")
    key = jax.random.PRNGKey(3)
    old = collect_discrete(key, params, 200, (0.0, 90.0, 180.0, 270.0))
    new = collect_discrete_actions(key, params, 200, scaling_maze.rlvc_actions(1))
    for x, y in zip(old, new, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    data = scaling_maze.rlvc_data(3, 300, 0, "position")
    assert data.action.dtype == np.int32 and 0 <= data.action.min() <= data.action.max() < 16
    settings = {**scaling_maze.DEFAULTS, **TINY, "percepts": "position", "n_eval_starts": 20,
                "horizon": 10}  # fmt: skip
    row = scaling_maze.run_learner("rlvc", 3, 600, 0, settings)
    assert row["actions"] == 16 and row["size"] >= 1 and np.isfinite(row["normalized_score"])
    assert row["action_tests_per_component"] is None and row["ignored_fraction"] is None


class _Q:
    """A stand-in model whose Q is ``f(action)``."""

    def __init__(self, f):
        self.f = f

    def q(self, obs, action):
        return self.f(np.asarray(action))


def test_ignored_sensitivity_is_zero_for_a_q_blind_to_them_and_scales_with_them():
    data = scaling_maze.maze_data(4, 500, 0, "position")
    heading = _Q(lambda a: np.cos(np.radians(a[:, 0])))
    assert scaling_maze.ignored_sensitivity(heading, data, 4, 0) == 0.0
    both = [scaling_maze.ignored_sensitivity(_Q(lambda a, w=w: np.cos(np.radians(a[:, 0]))
                                                  + w * a[:, 3]), data, 4, 0)
            for w in (0.1, 0.2)]  # fmt: skip
    assert 0 < both[0] < both[1] and both[1] == pytest.approx(2 * both[0], rel=0.05)
    assert scaling_maze.ignored_sensitivity(heading, data, 2, 0) is None


def test_maze_data_extends_the_paper_data():
    one = scaling_maze.maze_data(1, 300, 0, "position")
    three = scaling_maze.maze_data(3, 300, 0, "position")
    assert one.action.shape == (300, 1) and three.action.shape == (300, 3)
    np.testing.assert_array_equal(one.obs.real, three.obs.real)  # the same starts
    np.testing.assert_array_equal(one.action[:, 0], three.action[:, 0])  # and headings


def test_exponents_are_log_log_slopes():
    rows = [{"learner": "x", "d": d, "size": 10 * d**2, "fit_seconds": 3.0 * d, "seed": s,
             "greedy_us": (1.0 + s) * d**0.5} for d in (1, 2, 4, 8) for s in (0, 1)]  # fmt: skip
    e = scaling_actions.exponents(rows)["x"]
    assert e == {"size": pytest.approx(2.0), "fit_seconds": pytest.approx(1.0),
                 "greedy_us": pytest.approx(0.5)}  # fmt: skip
    old = [{k: v for k, v in r.items() if k != "greedy_us"} for r in rows]  # older rows
    assert scaling_actions.exponents(old)["x"] == {"size": pytest.approx(2.0),
                                                   "fit_seconds": pytest.approx(1.0)}  # fmt: skip
    assert scaling_actions.exponents([rows[0]]) == {}


def test_cli_errors_and_chain_dispatch(tmp_path, capsys):
    assert cli(["scaling-actions", "--family", "cube", "--dims", "0", "--out",
                str(tmp_path / "c")]) == 2  # fmt: skip
    assert "dims must be >= 1" in capsys.readouterr().err
    assert cli(["scaling-actions", "--family", "cube", "--learners", "nope"]) == 2
    assert cli(["scaling-actions", "--family", "chain", "--dims", "1", "2", "--n", "600",
                "--no-warm", "--out", str(tmp_path / "chain")]) == 0  # fmt: skip
    saved = json.loads((tmp_path / "chain" / "results.json").read_text())
    assert [r["n_dims"] for r in saved] == [1, 2]
