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
    assert "forest_cuts" in capsys.readouterr().err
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
    assert "forest_alpha" in err[1] and "window" in err[2]
