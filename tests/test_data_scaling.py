"""experiments/data_scaling.py: the same interactions through two percepts, scored, resumable."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rljc_jax import RLJCConfig
from rljc_jax.experiments import data_scaling as D
from rljc_jax.experiments.config import TrainConfig
from rljc_jax.tree import REAL

pytestmark = pytest.mark.slow  # an experiment, a notebook or a full fit per test

TINY = TrainConfig(n_eval_starts=30, horizon=30, reference_grid=30, value_grid=12,
                   rljc=RLJCConfig(max_iterations=6))  # fmt: skip


def test_both_percepts_see_the_same_interactions(shared_cache_dir, monkeypatch):
    monkeypatch.setenv("RLJC_CACHE_DIR", str(shared_cache_dir))  # one SIFT vocabulary
    from rljc_jax.envs import get_maze
    from rljc_jax.experiments import train as T

    params = get_maze("paper")
    _, _, sense = T.build_sensor(TINY)
    d = D.datasets(TINY, params, sense, 300, seed=1)
    vis, pos = d["visual"], d["position"]
    np.testing.assert_array_equal(vis.action, pos.action)
    np.testing.assert_array_equal(vis.reward, pos.reward)
    np.testing.assert_array_equal(vis.done, pos.done)
    # the visual percepts are those the sensor sees at the recorded positions
    np.testing.assert_array_equal(vis.obs.bits, np.asarray(sense(pos.obs.real).bits))
    np.testing.assert_array_equal(vis.next_obs.bits, np.asarray(sense(pos.next_obs.real).bits))


def test_sweep_writes_results_and_resumes(tmp_path, shared_cache_dir, monkeypatch):
    monkeypatch.setenv("RLJC_CACHE_DIR", str(shared_cache_dir))
    out = tmp_path / "ds"
    results = D.run([800], seeds=[0], out=out, base=TINY)
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert [(r["percepts"], r["n"], r["seed"]) for r in rows] == [
        ("visual", 800, 0),
        ("position", 800, 0),
    ]
    assert (out / "scaling.png").stat().st_size > 0
    for r in results:
        assert 0.0 <= r.success_rate <= 1.0 and np.isfinite(r.normalized_score)
        assert r.fit_seconds > 0 and r.iterations >= 1
        assert r.joint_classes == 1 + r.percept_tests + r.action_tests
    # a second call with resume finds nothing to do and keeps the rows
    again = D.run([800], seeds=[0], out=out, base=TINY, resume=True)
    assert [D.asdict(r) for r in again] == rows
    assert json.loads((out / "results.json").read_text())["runs"] == rows
    # a partial resume runs only what is missing: here the other percept kind of a new size
    more = D.run([800, 600], percepts=["position"], seeds=[0], out=out, base=TINY, resume=True)
    assert [(r.percepts, r.n) for r in more] == [("visual", 800), ("position", 800),
                                                 ("position", 600)]  # fmt: skip
    # other settings: refused, the file is kept
    other = TINY.replace(window=160)
    with pytest.raises(ValueError, match="other settings"):
        D.run([800], seeds=[0], out=out, base=other, resume=True)
    assert len(json.loads((out / "results.json").read_text())["runs"]) == 3


def test_position_percepts_are_split_by_real_tests(shared_cache_dir, monkeypatch):
    monkeypatch.setenv("RLJC_CACHE_DIR", str(shared_cache_dir))  # not the user's cache
    import rljc_jax as rj
    from rljc_jax.envs import get_maze
    from rljc_jax.experiments import train as T

    params = get_maze("paper")
    _, _, sense = T.build_sensor(TINY)
    data = D.datasets(TINY, params, sense, 2000, seed=0)["position"]
    model = rj.fit(data, TINY.rljc_config(), [0.0], [360.0])
    kinds = model.tree.kind[: model.tree.n_nodes]
    assert model.n_percept_tests == int(np.sum(kinds == REAL)) > 0


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown percepts"):
        D.run([100], percepts=["pixels"], out=tmp_path)
    with pytest.raises(ValueError, match="sizes"):
        D.run([], out=tmp_path)
