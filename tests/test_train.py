"""End-to-end test of ``rljc train`` (experiments/train.py) with a tiny budget, as a subprocess."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # an experiment, a notebook or a full fit per test

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "--n-interactions", "1500",
    "--max-iterations", "4",
    "--n-eval-starts", "40",
    "--horizon", "30",
    "--reference-grid", "30",
    "--value-grid", "20",
    "--forest",
    "--forest-trees", "3",
    "--forest-iterations", "3",
    "--forest-regrow-every", "2",
    "--rounds", "2",
    "--round-size", "400",
    "--extra-trees",
    "--extra-trees-trees", "4",
    "--extra-trees-iterations", "2",
]  # fmt: skip
FINAL = ["--final-trees", "4"]  # the last round's forest: 4 trees (the full run's)
PAPER_ONLY = ["--no-forest", "--no-extra-trees", "--rounds", "0"]
LEARNERS = ["rljc-paper", "rlvc", "rljc-forest", "rljc-forest-refined", "fqi-extra-trees"]
FILES = [
    "metrics.json",
    "policy.png",
    "values.png",
    "growth.png",
    "tapestry.png",
    "model.npz",
    "rlvc_model.npz",
    "checkpoint.npz",
    "state.json",
    "forest_model.npz",
    "forest_checkpoint.npz",
    "rounds.json",
    "rounds_data.npz",
]
SCORES = [
    "normalized_score",
    "success_rate",
    "mean_return",
    "steps_to_exit",
    "value_correlation",
    "policy_agreement",
]
STAGES = ["tapestry_sift", "collection", "ground_truth", "ground_truth_wait", "learning",
          "evaluation", "rlvc", "figures", "total"]  # fmt: skip


_SHARED: dict = {}  # the module's one cache folder (vocabulary, compiled kernels)


@pytest.fixture(scope="module", autouse=True)
def _shared_cache(shared_cache_dir):
    """Every run of this module shares one cache folder (the session's, conftest.py), so the
    later runs reuse the compiled kernels and the SIFT vocabulary of the first (the results do
    not depend on it; the suite's time does)."""
    _SHARED["dir"] = shared_cache_dir
    yield
    _SHARED.clear()


def _train(out: Path, *extra: str, env_extra: dict | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, **(env_extra or {}))
    env["RLJC_CACHE_DIR"] = str(_SHARED.get("dir", out.parent / "cache"))
    cmd = [sys.executable, "-m", "rljc_jax.cli", "train", *TINY, "--out", str(out), *extra]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "full"
    proc = _train(out, *FINAL)
    assert proc.returncode == 0, proc.stderr
    return out, proc


def _comparable(metrics: dict, paper_only: bool = False) -> dict:
    """Metrics without wall-clock seconds and run bookkeeping (and, ``paper_only``, without
    the forest and the baselines)."""
    drop = ("seconds", "resumed", "config") + (("learners", "rounds") if paper_only else ())
    m = {k: v for k, v in metrics.items() if k not in drop}
    if m.get("rlvc"):
        m["rlvc"] = {k: v for k, v in m["rlvc"].items() if k != "seconds"}
    for key in ("learners", "rounds"):
        if m.get(key):
            m[key] = [{k: v for k, v in e.items() if "seconds" not in k} for e in m[key]]
    return m


def test_every_output_file(full_run):
    out, proc = full_run
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in ("policy.png", "values.png", "growth.png", "tapestry.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert "iter    0 | joint classes" in proc.stdout  # one progress line per iteration


def test_metrics_keys_and_ranges(full_run):
    out, _ = full_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["interactions"] == 1500 and m["seed"] == 0
    assert 0 <= m["iterations"] <= 4
    assert m["joint_classes"] == 1 + m["visual_tests"] + m["action_tests"]
    assert all(isinstance(m[k], int) for k in ("joint_classes", "visual_tests", "action_tests"))
    assert set(STAGES) <= set(m["seconds"])
    assert all(m["seconds"][s] >= 0 for s in STAGES)
    assert m["seconds"]["total"] >= m["seconds"]["evaluation"]
    for block in (m, m["rlvc"]):
        for k in SCORES:
            assert k in block
        assert 0.0 <= block["success_rate"] <= 1.0
        assert 0.0 <= block["mean_return"] <= 100.0
        assert -1.0 <= block["value_correlation"] <= 1.0
        assert 0.0 <= block["policy_agreement"] <= 1.0
        assert math.isfinite(block["normalized_score"])
    rlvc = m["rlvc"]
    assert rlvc["n_values"] == 4 * rlvc["classes"] and rlvc["interactions"] == 1500
    assert m["reference"]["success_rate"] >= 0.9  # the fine reference solves the maze
    assert m["random"]["mean_return"] < m["reference"]["mean_return"]
    assert set(m["versions"]) >= {"python", "jax", "numpy", "opencv"}
    assert m["paper"]["joint_classes"] == 896


def test_learners_and_rounds(full_run):
    out, proc = full_run
    m = json.loads((out / "metrics.json").read_text())
    assert [e["name"] for e in m["learners"]] == LEARNERS
    for e in m["learners"]:
        assert {"interactions", "seconds", "leaves", "bytes", *SCORES[:3]} <= set(e)
        assert 0.0 <= e["success_rate"] <= 1.0 and 0.0 <= e["policy_agreement"] <= 1.0
        assert e["leaves"] > 0 and e["bytes"] > 0
    paper, forest, refined = m["learners"][0], m["learners"][2], m["learners"][3]
    assert paper["normalized_score"] == m["normalized_score"]  # the top level is rljc-paper
    assert paper["leaves"] == m["joint_classes"]
    assert forest["interactions"] == 1500 and refined["interactions"] == 1500 + 2 * 400
    assert [r["round"] for r in m["rounds"]] == [1, 2]
    assert [r["interactions"] for r in m["rounds"]] == [1900, 2300]
    assert refined["normalized_score"] == m["rounds"][-1]["normalized_score"]
    assert "round 2: 2300 interactions" in proc.stdout
    import rljc_jax as rj

    model = rj.load(out / "forest_model.npz")
    assert isinstance(model, rj.RLJCForest) and model.n_leaves == refined["leaves"]
    assert model.n_samples == 2300
    assert model.n_trees == 4  # --final-trees: the last round's forest; the others have 3
    assert forest["leaves"] < refined["leaves"]


def test_model_loads(full_run):
    import numpy as np

    import rljc_jax as rj

    out, _ = full_run
    m = json.loads((out / "metrics.json").read_text())
    model = rj.load(out / "model.npz")
    assert model.complete and model.n_leaves == m["joint_classes"]
    assert model.n_action_tests == m["action_tests"]
    np.testing.assert_array_equal(model.action_low, [0.0])
    np.testing.assert_array_equal(model.action_high, [360.0])


def test_interrupt_then_resume_equals_uninterrupted(full_run, tmp_path):
    """Ctrl-C during the paper's fit, then during the refinement rounds: each --resume goes on
    from the last checkpoint, and the end result equals the uninterrupted run."""
    full, _ = full_run
    out = tmp_path / "resumed"
    stopped = _train(out, *FINAL, env_extra={"RLJC_TRAIN_INTERRUPT_AFTER": "1"})
    assert stopped.returncode == 130, stopped.stderr
    assert "interrupted" in stopped.stderr and "--resume" in stopped.stderr
    state = json.loads((out / "state.json").read_text())
    assert state["iteration"] == 1 and not state["complete"]
    assert not (out / "metrics.json").exists()

    second = _train(out, *FINAL, "--resume", env_extra={"RLJC_TRAIN_INTERRUPT_AFTER_ROUND": "1"})
    assert second.returncode == 130, second.stderr
    assert "resuming from" in second.stdout
    assert "iter    1 |" not in second.stdout  # iterations 0 and 1 are not redone
    rounds = json.loads((out / "rounds.json").read_text())
    assert [r["round"] for r in rounds["rounds"]] == [1]

    resumed = _train(out, *FINAL, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming the forest after round 1 (1900 interactions)" in resumed.stdout
    assert "round 1:" not in resumed.stdout and "round 2: 2300 interactions" in resumed.stdout
    a = json.loads((full / "metrics.json").read_text())
    b = json.loads((out / "metrics.json").read_text())
    assert b["resumed"] is True
    assert _comparable(a) == _comparable(b)


def test_paper_only_run(tmp_path):
    """Without the forest and the baselines, ``learners`` holds the paper's RLJC and RLVC."""
    proc = _train(tmp_path / "paper", *PAPER_ONLY, "--max-iterations", "1", "--no-rlvc")
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "paper" / "metrics.json").read_text())
    assert [e["name"] for e in m["learners"]] == ["rljc-paper"] and m["rounds"] is None
    assert m["rlvc"] is None


def test_resume_refuses_other_settings(full_run):
    out, _ = full_run
    proc = _train(out, *FINAL, "--resume", "--alpha", "0.01")
    assert proc.returncode != 0
    # the final forest (--final-trees) collects no more rounds
    more = _train(out, *FINAL, "--resume", "--rounds", "3")
    assert more.returncode == 2 and "final one" in more.stderr, more.stderr
    assert "other settings" in proc.stderr


def test_cli_help_and_validation():
    proc = subprocess.run(
        [sys.executable, "experiments/train.py", "--help"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0 and "--n-interactions" in proc.stdout and "--resume" in proc.stdout
    from rljc_jax.experiments.config import TrainConfig

    with pytest.raises(ValueError, match="n_interactions"):
        TrainConfig(n_interactions=0)
    with pytest.raises(ValueError, match="maze"):
        TrainConfig(maze="nowhere")
    with pytest.raises(ValueError, match="alpha"):
        TrainConfig().replace(alpha=2.0)
    assert TrainConfig(seed=3).rljc.seed == 3  # one seed per run
    with pytest.raises(ValueError, match="reference_grid must be >= 2"):
        TrainConfig(reference_grid=1)
    with pytest.raises(ValueError, match="forest_cuts"):
        TrainConfig(forest_cuts="extra")
    with pytest.raises(ValueError, match="forest_alpha"):
        TrainConfig(forest_alpha=0.0)
    with pytest.raises(TypeError, match="forest_targets"):  # per-tree targets: fit_bagged's
        TrainConfig(forest_targets="per-tree")
    with pytest.raises(ValueError, match="forest_self_loops must be"):
        TrainConfig(forest_self_loops="skip")
    TrainConfig(forest_growth="fixed-point", forest_self_loops="stay")  # both growths take it
    with pytest.raises(ValueError, match="final_trees must be >= 1"):
        TrainConfig(forest=True, rounds=1, final_trees=0)
    with pytest.raises(ValueError, match="needs --rounds"):
        TrainConfig(forest=True, final_trees=20)
    with pytest.raises(ValueError, match="forest_self_loops must be"):  # no longer a choice
        TrainConfig(forest_self_loops="repeat")
    with pytest.raises(ValueError, match="round_iterations sets"):
        TrainConfig(forest=True, round_iterations=8)
    with pytest.raises(ValueError, match="round_iterations must be >= 1"):
        TrainConfig(forest=True, rounds=1, round_iterations=0)
    from rljc_jax.experiments.refit_final import _run_config

    warm = TrainConfig(forest=True, rounds=2, round_iterations=8)
    with pytest.raises(ValueError, match="round-iterations"):
        _run_config({"config": warm.flat()}, 20)


def test_resume_settings_default_a_field_an_older_checkpoint_lacks(tmp_path):
    from rljc_jax.experiments.config import TrainConfig
    from rljc_jax.experiments.train import STATE, check_resume_settings

    saved = TrainConfig().result_fields()
    saved.pop("bonferroni")  # written before the option existed
    (tmp_path / STATE).write_text(json.dumps({"config": saved}))
    check_resume_settings(TrainConfig(), tmp_path)  # the default: same run
    with pytest.raises(ValueError, match="bonferroni"):
        check_resume_settings(TrainConfig().replace(bonferroni=False), tmp_path)


def test_refit_final_equals_the_runs_own_last_round(full_run, tmp_path):
    """``rljc refit-final`` rebuilds a finished run's database and fits its last forest again:
    with the run's own ``--final-trees`` it reproduces the run's last round exactly."""
    import numpy as np

    import rljc_jax as rj

    full, _ = full_run
    env = dict(os.environ, RLJC_CACHE_DIR=str(_SHARED["dir"]))
    cmd = [sys.executable, "-m", "rljc_jax.cli", "refit-final", str(full), "--final-trees", "4",
           "--out", str(tmp_path / "refit")]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    a = json.loads((full / "metrics.json").read_text())
    b = json.loads((tmp_path / "refit" / "metrics.json").read_text())
    assert b.pop("refit_from") == str(full) and b["config"]["final_trees"] == 4
    assert _comparable(a) == _comparable(b)
    one, two = rj.load(full / "forest_model.npz"), rj.load(tmp_path / "refit" / "forest_model.npz")
    np.testing.assert_array_equal(one.values, two.values)
    from rljc_jax.experiments import refit_final

    with pytest.raises(ValueError, match="not a finished refined run"):
        refit_final.refit_final(tmp_path, 4, tmp_path / "other")
