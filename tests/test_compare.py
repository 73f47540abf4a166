"""`rljc compare` end to end on a tiny budget: the learners' rows, the forest's settings from
the command line, resume, and one-line errors."""

import json

import numpy as np
import pytest

from rljc_jax.experiments import compare as C

TINY = ["--sizes", "400", "--percepts", "position", "--seeds", "0", "--n-eval-starts", "30",
        "--horizon", "30", "--reference-grid", "30", "--value-grid", "12", "--forest-trees",
        "2", "--forest-iterations", "2", "--forest-regrow-every", "1"]  # fmt: skip


@pytest.mark.slow
def test_compare_writes_rows_plots_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("RLJC_CACHE_DIR", str(tmp_path / "cache"))
    # `rljc compare` must not switch the persistent compilation cache on for every later test
    # of the session (a process-wide setting; make test's workers enable their own, fresh one
    # in conftest.py before any test, and a second enable has no effect)
    monkeypatch.setenv("RLJC_NO_COMPILE_CACHE", "1")
    out = tmp_path / "cmp"
    args = [*TINY, "--learners", "rljc-forest", "random", "reference", "--out", str(out),
            "--forest-cuts", "random", "--no-forest-bootstrap",
            "--forest-alpha", "0.9"]  # fmt: skip
    assert C.main(args) == 0
    saved = json.loads((out / "results.json").read_text())
    rows = saved["runs"]
    assert [r["learner"] for r in rows] == ["rljc-forest", "random", "reference"]
    s = saved["settings"]
    assert (s["forest_cuts"], s["forest_bootstrap"], s["forest_alpha"]) == ("random", False, 0.9)
    forest = rows[0]
    assert forest["leaves"] > 2 and np.isfinite(forest["normalized_score"])
    assert 0.0 <= forest["success_rate"] <= 1.0 and forest["seconds"] > 0
    assert (rows[1]["normalized_score"], rows[2]["normalized_score"]) == (0.0, 1.0)
    for name in ("score.png", "size.png", "table.md"):
        assert (out / name).stat().st_size > 0
    capsys.readouterr()
    assert C.main([*args, "--resume"]) == 0  # nothing left to do: the rows are kept
    assert "score" not in capsys.readouterr().out.split("wrote")[0]
    assert json.loads((out / "results.json").read_text())["runs"] == rows
    # a file written before the forest's cuts were a setting: its runs had the default
    older = {**saved, "settings": {k: v for k, v in s.items() if k != "forest_cuts"}}
    (out / "results.json").write_text(json.dumps(older))
    best = list(args)
    best[best.index("--forest-cuts") + 1] = "best"
    assert C.main([*best, "--resume"]) == 0  # read as the default: nothing to run
    assert json.loads((out / "results.json").read_text())["runs"] == rows
    assert C.main([*args, "--resume"]) == 2  # not the default: other settings
    assert "--forest-cuts" in capsys.readouterr().err
    assert s["window"] == 192  # the sensor's window is a setting too (--window)
    assert C.main([*best, "--window", "256", "--resume"]) == 2
    assert "window" in capsys.readouterr().err


def test_bad_arguments_are_one_line_errors(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("RLJC_NO_COMPILE_CACHE", "1")
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert C.main([*TINY, "--out", str(blocker / "sub")]) == 2
    assert C.main([*TINY, "--forest-alpha", "1.5", "--out", str(tmp_path / "x")]) == 2
    assert C.main([*TINY, "--window", "0", "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("rljc compare: error:") for line in err)
    assert "--forest-alpha" in err[1] and "--window" in err[2]


def _run(learner, percepts, n, seed, score, leaves=100):
    return {"learner": learner, "percepts": percepts, "n": n, "seed": seed,
            "normalized_score": score, "success_rate": score, "mean_return": 1.0,
            "value_correlation": 0.9, "policy_agreement": 0.8, "seconds": 2.0,
            "leaves": leaves, "bytes": None if leaves is None else 8 * leaves}  # fmt: skip


def test_report_labels_each_run_with_its_recipe_and_keeps_a_run_once(tmp_path, capsys):
    from rljc_jax.experiments import compare_report as R
    from rljc_jax.experiments.config import TrainConfig

    defaults = {k: v for k, v in R.defaults().items() if k not in ("seed", "n_interactions")}
    a = {"settings": defaults, "runs": [_run("rljc-paper", "visual", 10000, 0, 0.3),
                                        _run("rljc-forest", "visual", 10000, 0, 0.5),
                                        _run("rljc-forest", "visual", 10000, 1, 0.7)]}  # fmt: skip
    # another recipe: bagged trees and a wider window; settings an old file lacks are defaults
    b_settings = {**defaults, "forest_growth": "fixed-point", "forest_trees": 30, "window": 256,
                  "forest_iterations": 7}  # fmt: skip
    del b_settings["extra_trees_trees"]
    b = {"settings": b_settings,
         "runs": [_run("rljc-forest", "visual", 10000, 0, 0.6),
                  _run("rljc-forest", "position", 10000, 0, 0.8),
                  _run("random", "visual", 10000, 0, 0.0, None),
                  _run("rljc-forest", "visual", 10000, 1, 0.9)]}  # fmt: skip
    # rljc train's metrics.json: its learners, visual percepts, its config
    config = TrainConfig(seed=2, window=256, forest=True, rounds=3, round_size=10000).flat()
    train = {"config": config, "learners": [
        {"name": "rljc-forest-refined", "interactions": 40000, "normalized_score": 0.85,
         "success_rate": 0.9, "mean_return": 3.0, "value_correlation": 0.99,
         "policy_agreement": 0.95, "seconds": 100.0, "leaves": 5, "bytes": 40}]}  # fmt: skip
    paths = []
    for name, d in (("a.json", a), ("b.json", b), ("metrics.json", train), ("a2.json", a)):
        paths.append(tmp_path / name)
        paths[-1].write_text(json.dumps(d))
    rows, dropped = R.load_runs(paths)
    labels = [r["label"] for r in rows]
    # the iterations do not apply to fixed-point trees; their default leaf size (5) is shown
    bagged = "rljc-forest [window=256, growth=fixed-point, trees=30, min_leaf=5]"
    assert labels == ["rljc-paper", "rljc-forest", "rljc-forest", bagged,
                      "rljc-forest [growth=fixed-point, trees=30, min_leaf=5]", "random", bagged,
                      "rljc-forest-refined [window=256]"]  # fmt: skip
    assert (rows[-1]["n"], rows[-1]["seed"], rows[-1]["percepts"]) == (40000, 2, "visual")
    assert len(dropped) == 3 and all("a2.json" in line for line in dropped)  # a.json again
    out = tmp_path / "rep"
    assert C.main(["--report", *map(str, paths), "--out", str(out)]) == 0
    table = (out / "table.md").read_text().splitlines()
    row = next(line for line in table if f"| visual | 10000 | {bagged} |" in line)
    assert "| 0.750 (0.600 / 0.900) |" in row  # mean over seeds, then each seed
    assert next(line for line in table if "| visual | 10000 | rljc-forest |" in line).count(
        "0.600 (0.500 / 0.700)") == 1  # fmt: skip
    visual = [line.split(" | ")[2] for line in table[2:] if line.startswith("| visual")]
    assert visual[:2] == ["rljc-paper", "rljc-forest"]  # the learners' order, then the recipes
    for name in ("score.png", "size.png"):
        assert (out / name).stat().st_size > 0
    assert "skipped" in capsys.readouterr().out
    # FILE#learner keeps those learners of a file
    only, _ = R.load_runs([f"{paths[1]}#random,rljc-paper", paths[2]])
    assert [r["learner"] for r in only] == ["random", "rljc-forest-refined"]
    # bad files: one-line errors
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"x": 1}))
    for bad in ("bad.json", "other.json", "missing.json", "a.json#nobody"):
        assert C.main(["--report", str(tmp_path / bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("rljc compare: error: --report:") for line in err)
