"""``rljc refit-final``: a finished refined run's last forest, fitted again with more trees.

``rljc train --rounds R --final-trees N`` collects every round with forests of
``--forest-trees`` trees and fits only the last round's forest (the one it returns) with ``N``.
The rounds before the last are then exactly those of the same run without ``--final-trees``,
and so is the last round's collection (by the forest of round ``R - 1``). So for a finished run
this command gives the result of its ``--final-trees N`` twin without collecting again: it
rebuilds the run's database (its random interactions and the moves saved in
``rounds_data.npz``), fits the last round's forest with ``N`` trees and scores it as ``rljc
train`` does. It writes, into ``--out``, ``forest_model.npz`` and ``metrics.json``: the run's,
with the last round, the ``rljc-forest-refined`` entry and ``config.final_trees`` replaced,
and ``refit_from`` naming the run. ``tests/test_train.py`` checks it against ``rljc train
--final-trees`` itself. An ``--out`` that holds another run is refused unless ``--overwrite``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from rljc_jax.cache import enable_compilation_cache
from rljc_jax.envs import get_maze
from rljc_jax.experiments import refine as refinement
from rljc_jax.experiments import train as T
from rljc_jax.experiments import usage
from rljc_jax.experiments.config import TrainConfig
from rljc_jax.experiments.learners import LEARNERS
from rljc_jax.io import write_json

__all__ = ["refit_final", "main"]

PROG = "rljc refit-final"
DESCRIPTION = (
    "Fit the last forest of a finished 'rljc train --forest --rounds R' run again with more "
    "trees, as its '--final-trees N' twin would, without collecting again: the run's database "
    "is rebuilt from its seed and its saved rounds, and the new forest is scored as rljc train "
    "scores it. OUT gets forest_model.npz and the run's metrics.json with the last round "
    "replaced."
)
RUN_FILES = ("metrics.json", "forest_model.npz")
"""The files a refit writes (a folder that holds them holds another run)."""


def _run_config(metrics: dict, final_trees: int) -> TrainConfig:
    cfg = TrainConfig.from_flat(metrics["config"])
    if not cfg.forest or not cfg.rounds:
        raise ValueError("the run has no refinement rounds (rljc train --forest --rounds R)")
    if cfg.round_iterations is not None:
        raise ValueError("the run's rounds started from the forest of the round before "
                         "(--round-iterations), which the run does not keep: refit with "
                         "rljc train --final-trees instead")  # fmt: skip
    return cfg.replace(final_trees=int(final_trees), resume=False)


def refit_final(run: Path, final_trees: int, out: Path, overwrite: bool = False) -> dict:
    """Fit ``run``'s last forest again with ``final_trees`` trees; returns the metrics.

    Refuses (``ValueError``, before writing anything) a ``run`` that is not a finished
    refined run, an ``out`` it cannot write and one that holds another run (unless
    ``overwrite``)."""
    if final_trees < 1:
        raise usage.UsageError(f"--final-trees must be >= 1, got {final_trees}")
    out = usage.check_out(out)
    usage.check_fresh(out, RUN_FILES, overwrite, resumable=False)
    run = Path(run)
    try:
        metrics = json.loads((run / "metrics.json").read_text())
        saved = np.load(run / refinement.ROUNDS_DATA)
        moves = [saved[k] for k in refinement.MOVES]
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{run}: not a finished refined run ({e})") from None
    cfg = _run_config(metrics, final_trees)
    if len(metrics.get("rounds") or []) != cfg.rounds:
        raise ValueError(f"{run}: the run did not finish its {cfg.rounds} rounds")
    folder = usage.make_out(out)
    if cfg.compile_cache:
        enable_compilation_cache()
    params = get_maze(cfg.maze)
    _, _, sense = T.build_sensor(cfg)
    data, _ = T.collect(cfg, params, sense)
    data = refinement.concat_transitions(data, T.sensed_transitions(sense, *moves))
    print(f"rljc refit-final: {run}, {data.n} interactions, the last round's forest with "
          f"{final_trees} trees", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    forest = refinement.fit_forest(refinement.final_round(cfg), data,
                                   label=f"round {cfg.rounds}")  # fmt: skip
    fit_seconds = time.perf_counter() - t0
    forest.save(folder / "forest_model.npz")
    positions, is_exit, _, reference_map = T.reference_values(cfg, params)
    scores = T.score_model(cfg, params, sense, forest, positions, reference_map, is_exit)
    metrics = with_last_round(metrics, cfg, forest, scores, fit_seconds)
    metrics["refit_from"] = str(run)
    write_json(folder / "metrics.json", metrics)
    print(f"round {cfg.rounds}: score {scores['normalized_score']:.3f}, success "
          f"{scores['success_rate']:.3f}, value corr. {scores['value_correlation']:.3f}, "
          f"{forest.n_leaves} leaves ({fit_seconds:.1f} s); wrote {folder / 'metrics.json'}",
          flush=True)  # fmt: skip
    return metrics


def with_last_round(
    metrics: dict, cfg: TrainConfig, forest, scores: dict, fit_seconds: float
) -> dict:
    """``metrics`` (a run's) with its last round, its ``rljc-forest-refined`` entry and its
    config replaced by ``forest``'s (fitted in ``fit_seconds``, scored ``scores``)."""
    metrics = json.loads(json.dumps(metrics))  # a deep copy
    last = metrics["rounds"][-1]
    extra = fit_seconds - last["fit_seconds"]
    last.update(scores, leaves=forest.n_leaves, fit_seconds=round(fit_seconds, 3))
    last["seconds"] = round(last["seconds"] + extra, 3)
    learners = metrics["learners"]
    for i, e in enumerate(learners):
        if LEARNERS.get(e["name"]) is not None and LEARNERS[e["name"]].closed_loop:
            learners[i] = refinement.learner_entry(e["name"], last["interactions"], last,
                                                   e["seconds"] + extra, forest)  # fmt: skip
    metrics["config"] = cfg.flat()
    return metrics


def parser() -> usage.Parser:
    """The options of ``rljc refit-final``."""
    p = usage.Parser(PROG, DESCRIPTION, usage="%(prog)s RUN --final-trees N --out OUT [options]")
    p.add_argument(
        "run",
        type=Path,
        metavar="RUN",
        help="output folder of a finished rljc train --forest --rounds R run",
    )
    p.add_argument("--final-trees", type=usage.integer(1), required=True, metavar="N",
                   help="trees of the last forest")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--overwrite", action="store_true",
                   help="write into an --out that holds another run's metrics.json or "
                        "forest_model.npz (without it such a refit is refused)")  # fmt: skip
    return p


def main(argv=None) -> int:
    """``rljc refit-final RUN --final-trees N --out OUT``; returns the exit status (2: a
    refused command line, one line on stderr)."""
    return usage.command(PROG, _main, argv)


def _main(argv) -> int:
    args = parser().parse_args(argv)
    refit_final(args.run, args.final_trees, args.out, overwrite=args.overwrite)
    return 0


if __name__ == "__main__":
    sys.exit(main())
