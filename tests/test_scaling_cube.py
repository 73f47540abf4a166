"""``rljc scaling-cube`` end to end on a tiny budget: every learner, the rows, the plot, resume."""

from __future__ import annotations

import json

import pytest

from rljc_jax.experiments import scaling_cube

pytestmark = pytest.mark.slow  # an experiment

TINY = {"forest_trees": 2, "forest_iterations": 2, "neural_iterations": 2, "et_trees": 3,
        "et_iterations": 2, "n_eval_starts": 50, "horizon": 20}  # fmt: skip


def test_every_learner_runs_and_resume_skips_finished_runs(tmp_path, capsys):
    out = tmp_path / "cube"
    rows = scaling_cube.run([2], 400, seeds=[0], out=out, settings=TINY)  # d = 1: other tests
    assert [(r["learner"], r["d"]) for r in rows] == [(x, 2) for x in scaling_cube.LEARNERS]
    for r in rows:
        assert 0.0 <= r["success_rate"] <= 1.0 and r["size"] >= 1 and r["fit_seconds"] >= 0
        if r["learner"] in ("rljc", "rljc-forest"):
            assert len(r["action_tests_per_component"]) == r["d"]
    rlvc = [r for r in rows if r["learner"] == "rlvc" and r["d"] == 2][0]
    assert rlvc["bytes"] > 0
    assert (out / "scaling.png").read_bytes()[:4] == b"\x89PNG"
    saved = json.loads((out / "results.json").read_text())
    assert len(saved["runs"]) == len(rows)
    capsys.readouterr()
    again = scaling_cube.run([2], 400, seeds=[0], out=out, settings=TINY, resume=True)
    assert again == rows and "score" not in capsys.readouterr().out  # nothing refitted
    with pytest.raises(ValueError, match="other settings"):
        scaling_cube.run([2], 400, seeds=[0], out=out, settings={**TINY, "horizon": 21},
                         resume=True)  # fmt: skip
