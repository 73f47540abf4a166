"""The ``rljc`` command line a user meets: ``--version``, every option's help and default, and
bad input refused before any work, as one line on stderr naming the flag, exit status 2, with
nothing left behind. Run in-process (``rljc_jax.cli.main``): each refusal is immediate."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

import rljc_jax as rj
from rljc_jax.cli import COMMANDS, main
from rljc_jax.experiments import (
    compare,
    data_scaling,
    refit_final,
    scaling_action_dims,
    scaling_actions,
    usage,
)
from rljc_jax.experiments import train as T
from rljc_jax.experiments.config import TrainConfig, build_parser


def _refused(capsys, argv, flag: str) -> str:
    """Run ``rljc ARGV``: status 2 and one stderr line naming ``flag``, no traceback."""
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert flag in lines[0], lines[0]
    assert lines[0].startswith(f"rljc {argv[0]}: error: "), lines[0]
    for internal in ("Traceback", "TrainConfig", "RLJCConfig"):
        assert internal not in captured.err
    return lines[0]


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"rljc {rj.__version__}\n"


def _parsers():
    yield "train", build_parser("rljc train")
    yield "data-scaling", data_scaling.parser()
    yield "scaling-actions", scaling_actions._parser("cube")
    yield "scaling-actions --family maze", scaling_actions._parser("maze")
    yield "scaling-actions --family chain", scaling_action_dims.parser()
    yield "compare", compare.parser()
    yield "refit-final", refit_final.parser()


def test_every_option_has_help_showing_its_default():
    for name, parser in _parsers():
        formatter = usage.HelpFormatter(name)
        for action in parser._actions:
            if action.dest == "help":
                continue
            assert action.help, (name, action.option_strings)
            text = formatter._get_help_string(action)
            if action.option_strings:
                assert "default" in text or "(required)" in text, (name, action.option_strings)
        assert parser.description.endswith(".") and parser.description[0].isupper(), name


@pytest.mark.parametrize("command", [*COMMANDS, "scaling-actions --family maze",
                                     "scaling-actions --family chain"])  # fmt: skip
def test_help_is_plain(command, capsys):
    assert main([*command.split(), "--help"]) == 0
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    assert first.startswith("usage: rljc ") and "{" not in first and len(first) < 80, first
    assert "(default" in out
    for word in ("issue", "study", "studies", "TrainConfig", "RLJCConfig."):
        assert word not in out, word


def test_scaling_actions_usage_line(capsys):
    assert main(["scaling-actions", "--help"]) == 0
    assert capsys.readouterr().out.splitlines()[0] == (
        "usage: rljc scaling-actions [--family FAMILY] [options]"
    )


BAD = [
    (["train", "--n-interactions", "-5"], "--n-interactions must be >= 1, got -5"),
    (["train", "--n-interactions", "x"], "--n-interactions"),
    (["train", "--max-leaves", "0"], "--max-leaves must be >= 1, got 0"),
    (["train", "--max-iterations", "-1"], "--max-iterations"),
    (["train", "--min-leaf-size", "0"], "--min-leaf-size"),
    (["train", "--fqi-max-iter", "0"], "--fqi-max-iter"),
    (["train", "--gamma", "1"], "--gamma must lie in [0, 1)"),
    (["train", "--gamma", "-0.1"], "--gamma"),
    (["train", "--gamma", "nan"], "--gamma"),
    (["train", "--alpha", "0"], "--alpha"),
    (["train", "--tau", "-1"], "--tau"),
    (["train", "--tau", "nan"], "--tau"),
    (["train", "--fqi-tol", "0"], "--fqi-tol"),
    (["train", "--action-alpha", "nan"], "--action-alpha"),
    (["train", "--epsilon", "nan"], "--epsilon"),
    (["train", "--epsilon", "0"], "--epsilon"),
    (["train", "--seed", "-1"], "--seed"),
    (["train", "--tapestry-seed", "-1"], "--tapestry-seed"),
    (["train", "--window", "0"], "--window"),
    (["train", "--n-eval-starts", "0"], "--n-eval-starts"),
    (["train", "--horizon", "0"], "--horizon"),
    (["train", "--reference-grid", "1"], "--reference-grid"),
    (["train", "--value-grid", "1"], "--value-grid"),
    (["train", "--forest-trees", "0"], "--forest-trees"),
    (["train", "--forest-iterations", "0"], "--forest-iterations"),
    (["train", "--forest-regrow-every", "0"], "--forest-regrow-every"),
    (["train", "--forest-alpha", "1"], "--forest-alpha"),
    (["train", "--forest-alpha", "nan"], "--forest-alpha"),
    (["train", "--forest-min-leaf", "0"], "--forest-min-leaf"),
    (["train", "--forest-workers", "0"], "--forest-workers"),
    (["train", "--forest-self-loops", "repeat"], "--forest-self-loops"),
    (["train", "--forest-targets", "joint"], "--forest-targets"),
    (["train", "--rounds", "-1"], "--rounds"),
    (["train", "--rounds", "1"], "--rounds"),  # rounds refine the forest: --forest needed
    (["train", "--forest", "--rounds", "1", "--round-size", "0"], "--round-size"),
    (["train", "--round-epsilon", "1.5"], "--round-epsilon"),
    (["train", "--round-epsilon", "nan"], "--round-epsilon"),
    (["train", "--forest", "--rounds", "1", "--final-trees", "0"], "--final-trees"),
    (["train", "--extra-trees-trees", "0"], "--extra-trees-trees"),
    (["train", "--extra-trees-iterations", "0"], "--extra-trees-iterations"),
    (["train", "--maze", "nowhere"], "--maze"),
    (["train", "--resume", "--overwrite"], "--overwrite"),
    (["data-scaling", "--sizes", "-100"], "--sizes must be >= 1, got -100"),
    (["data-scaling", "--sizes", "0"], "--sizes"),
    (["data-scaling", "--seeds", "-1"], "--seeds"),
    (["data-scaling", "--percepts", "pixels"], "--percepts"),
    (["data-scaling", "--window", "0"], "--window"),
    (["data-scaling", "--max-leaves", "0"], "--max-leaves"),
    (["data-scaling", "--n-eval-starts", "0"], "--n-eval-starts"),
    (["data-scaling", "--resume", "--overwrite"], "--overwrite"),
    (["scaling-actions", "--noise", "-1"], "--noise must be >= 0, got -1"),
    (["scaling-actions", "--noise", "nan"], "--noise"),
    (["scaling-actions", "--step", "0"], "--step"),
    (["scaling-actions", "--step", "1.5"], "--step"),
    (["scaling-actions", "--dims", "0"], "--dims"),
    (["scaling-actions", "--n", "0"], "--n "),
    (["scaling-actions", "--seeds", "-1"], "--seeds"),
    (["scaling-actions", "--learners", "nope"], "--learners"),
    (["scaling-actions", "--family", "nope"], "--family"),
    (["scaling-actions", "--forest-trees", "0"], "--forest-trees"),
    (["scaling-actions", "--forest-iterations", "0"], "--forest-iterations"),
    (["scaling-actions", "--neural-iterations", "0"], "--neural-iterations"),
    (["scaling-actions", "--nfq-samples", "0"], "--nfq-samples"),
    (["scaling-actions", "--et-trees", "0"], "--et-trees"),
    (["scaling-actions", "--et-iterations", "0"], "--et-iterations"),
    (["scaling-actions", "--n-eval-starts", "0"], "--n-eval-starts"),
    (["scaling-actions", "--horizon", "0"], "--horizon"),
    (["scaling-actions", "--action-alpha", "1"], "--action-alpha"),
    (["scaling-actions", "--action-alpha", "-0.1"], "--action-alpha"),
    (["scaling-actions", "--resume", "--overwrite"], "--overwrite"),
    (["scaling-actions", "--family", "maze", "--percepts", "pixels"], "--percepts"),
    (["scaling-actions", "--family", "maze", "--horizon", "-1"], "--horizon"),
    (["scaling-actions", "--family", "chain", "--dims", "0"], "--dims"),
    (["scaling-actions", "--family", "chain", "--n", "0"], "--n "),
    (["scaling-actions", "--family", "chain", "--states", "1"], "--states"),
    (["scaling-actions", "--family", "chain", "--seed", "-1"], "--seed"),
    (["compare", "--sizes", "-1"], "--sizes"),
    (["compare", "--seeds", "-1"], "--seeds"),
    (["compare", "--rounds", "0"], "--rounds"),
    (["compare", "--learners", "nope"], "--learners"),
    (["compare", "--round-epsilon", "2"], "--round-epsilon"),
    (["compare", "--forest-trees", "0"], "--forest-trees"),
    (["compare", "--forest-iterations", "0"], "--forest-iterations"),
    (["compare", "--forest-regrow-every", "0"], "--forest-regrow-every"),
    (["compare", "--forest-alpha", "nan"], "--forest-alpha"),
    (["compare", "--forest-min-leaf", "0"], "--forest-min-leaf"),
    (["compare", "--forest-self-loops", "repeat"], "--forest-self-loops"),
    (["compare", "--forest-targets", "joint"], "--forest-targets"),
    (["compare", "--extra-trees-trees", "0"], "--extra-trees-trees"),
    (["compare", "--extra-trees-iterations", "0"], "--extra-trees-iterations"),
    (["compare", "--window", "0"], "--window"),
    (["compare", "--n-eval-starts", "0"], "--n-eval-starts"),
    (["compare", "--horizon", "-1"], "--horizon"),
    (["compare", "--reference-grid", "1"], "--reference-grid"),
    (["compare", "--value-grid", "1"], "--value-grid"),
    (["compare", "--resume", "--overwrite"], "--overwrite"),
    (["refit-final", "RUN", "--final-trees", "0"], "--final-trees"),
]


@pytest.mark.parametrize(("argv", "flag"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_values_are_one_line_errors_naming_the_flag(argv, flag, tmp_path, capsys):
    out = tmp_path / "out"
    argv = [str(tmp_path / "run") if a == "RUN" else a for a in argv]
    _refused(capsys, [*argv, "--out", str(out)], flag)
    assert not any(tmp_path.iterdir())  # nothing written, no output folder


def _unwritable(tmp_path: Path) -> Path:
    """A folder nothing can be written under (``/proc`` where the tests run as root)."""
    if os.geteuid() == 0:
        return Path("/proc/rljc-test")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    return locked


OUT_COMMANDS = [
    ["train"],
    ["data-scaling"],
    ["scaling-actions"],
    ["scaling-actions", "--family", "chain"],
    ["compare"],
    ["refit-final", "RUN", "--final-trees", "3"],
]


@pytest.mark.parametrize("command", OUT_COMMANDS, ids=[" ".join(c) for c in OUT_COMMANDS])
def test_out_that_cannot_be_written_is_refused(command, tmp_path, capsys):
    command = [str(tmp_path / "run") if a == "RUN" else a for a in command]
    blocker = tmp_path / "file"
    blocker.write_text("")
    locked = _unwritable(tmp_path)
    for out in (blocker, blocker / "sub", locked / "sub"):
        line = _refused(capsys, [*command, "--out", str(out)], "--out")
        assert str(out) in line
    expected = {"file"} | ({locked.name} if locked.parent == tmp_path else set())
    assert {p.name for p in tmp_path.iterdir()} == expected
    assert blocker.read_text() == "" and not (locked / "sub").exists()


RUNS = [
    (["train"], "state.json", True),
    (["train"], "metrics.json", True),
    (["data-scaling"], "results.json", True),
    (["scaling-actions"], "results.json", True),
    (["scaling-actions", "--family", "chain"], "results.json", False),
    (["compare"], "results.json", True),
    (["refit-final", "RUN", "--final-trees", "3"], "metrics.json", False),
]


@pytest.mark.parametrize(("command", "name", "resumable"), RUNS,
                         ids=[f"{' '.join(c)} {n}" for c, n, _ in RUNS])  # fmt: skip
def test_a_fresh_run_over_another_is_refused(command, name, resumable, tmp_path, capsys):
    command = [str(tmp_path / "run") if a == "RUN" else a for a in command]
    out = tmp_path / "out"
    out.mkdir()
    (out / name).write_text("{}")
    line = _refused(capsys, [*command, "--out", str(out)], "--overwrite")
    assert "holds another run" in line and name in line
    assert ("--resume" in line) == resumable
    assert [p.name for p in out.iterdir()] == [name] and (out / name).read_text() == "{}"


@pytest.mark.slow  # a tiny run of the chain family: its fit compiles
def test_overwrite_deletes_the_old_runs_files_and_runs(tmp_path, capsys):
    out = tmp_path / "chain"
    out.mkdir()
    (out / "results.json").write_text("[]")
    (out / "notes.txt").write_text("mine")
    argv = ["scaling-actions", "--family", "chain", "--dims", "1", "--n", "200", "--no-warm",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 2
    assert main([*argv, "--overwrite"]) == 0
    assert [r["n_dims"] for r in json.loads((out / "results.json").read_text())] == [1]
    assert (out / "notes.txt").read_text() == "mine"  # not a run file: kept
    assert (out / "scaling.png").exists()


def test_overwrite_passes_the_checks_and_deletes_only_run_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("state.json", "checkpoint.npz", "rounds.json", "notes.txt"):
        (out / name).write_text("x")
    cfg = TrainConfig(out=str(out), overwrite=True, compile_cache=False)
    T.check_run(cfg)  # no refusal
    with pytest.raises(usage.UsageError, match="holds another run"):
        T.check_run(cfg.replace(overwrite=False))
    usage.make_out(out, T.RUN_FILES, overwrite=True)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_resume_with_a_checkpoint_but_no_state_says_what_it_found(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / T.CHECKPOINT).write_bytes(b"model")
    line = _refused(capsys, ["train", "--resume", "--out", str(out)], "--resume")
    assert "checkpoint.npz" in line and "state.json" in line and "no checkpoint" not in line
    assert [p.name for p in out.iterdir()] == [T.CHECKPOINT]


def test_resume_with_a_state_but_no_checkpoint_learns_from_scratch(tmp_path, capsys):
    cfg = TrainConfig(out=str(tmp_path), resume=True)
    (tmp_path / T.STATE).write_text(json.dumps({"config": cfg.result_fields()}))
    T.check_run(cfg)
    assert T._load_resume(cfg, tmp_path) == (None, 0.0)
    assert "holds state.json but no checkpoint.npz" in capsys.readouterr().out


def test_resume_with_other_settings_names_their_flags(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    saved = TrainConfig().result_fields()
    (out / T.STATE).write_text(json.dumps({"config": saved}))
    (out / T.CHECKPOINT).write_bytes(b"model")
    line = _refused(capsys, ["train", "--resume", "--alpha", "0.01", "--out", str(out)],
                    "--alpha 0.05 / 0.01")  # fmt: skip
    assert "other settings" in line
    (out / T.STATE).write_text("{not json")
    _refused(capsys, ["train", "--resume", "--out", str(out)], "not a run state")


def test_a_retired_setting_of_an_older_run_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    saved = {**TrainConfig().result_fields(), "forest_targets": "joint"}
    (out / T.STATE).write_text(json.dumps({"config": saved}))
    T.check_resume_settings(TrainConfig(), out)  # the value this version matches
    saved["forest_targets"] = "per-tree"
    (out / T.STATE).write_text(json.dumps({"config": saved}))
    with pytest.raises(usage.UsageError, match="--forest-targets 'per-tree'"):
        T.check_resume_settings(TrainConfig(), out)
    with pytest.raises(ValueError, match="no longer has"):
        TrainConfig.from_flat(saved)


def test_unknown_command_and_no_command(capsys):
    assert main(["nope"]) == 2 and main([]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("rljc: error:") for line in lines)


def test_flagged_names_flags():
    assert usage.flagged("TrainConfig.n_interactions must be >= 1, got -5") == (
        "--n-interactions must be >= 1, got -5"
    )
    assert usage.flagged("RLJCConfig.max_leaves: must be >= 1 (got 0)") == (
        "--max-leaves must be >= 1, got 0"
    )
    assert usage.flagged("argument --sizes: must be >= 1, got 0") == "--sizes must be >= 1, got 0"
    assert usage.flagged("argument --n: invalid int value: 'x'") == "--n: invalid int value: 'x'"
    assert usage.flagged("two\nlines") == "two lines"
