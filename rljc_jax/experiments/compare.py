"""``rljc compare``: every learner of the maze on the same interactions and the same
evaluation: the paper-faithful RLJC, the RLJC forest, the forest with closed-loop
refinement, FQI+Extra-Trees (with the ``baselines`` extra), RLVC, and the random and
reference policies that fix the normalized score's 0 and 1.

For each interaction budget ``n``, percept kind (``visual``: the sensor's words, ``position``:
the true ``(x, y)`` as two real components) and data seed, the learners fitted on random data
see the same ``n`` random interactions (those of ``rljc train`` and ``rljc data-scaling``);
RLVC sees the same number with the 4 discrete headings. The refined forest spends the same
budget ``n`` in total: ``n // (rounds + 1)`` random interactions, then ``rounds`` rounds of
closed-loop collection (``rljc_jax.experiments.refine``) that bring it to ``n``.

Every run is scored like ``rljc train`` and appended to ``results.json`` (``{"settings":
..., "runs": [...]}``) as it finishes; ``--resume`` skips the runs already there, and a fresh
comparison into a folder that holds another is refused unless ``--overwrite``. Two plots:
``score.png`` (score against interactions) and ``size.png`` (score against the model's
leaves), one line per learner, one panel per percept kind.

Usage::

    rljc compare --sizes 10000 40000 --percepts position visual --seeds 0 1 2 --out out/compare
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import rljc_jax as rj
from rljc_jax.cache import enable_compilation_cache, release_compiled
from rljc_jax.envs import collect_discrete, get_maze
from rljc_jax.envs.maze.evaluate import baselines
from rljc_jax.envs.maze.ground_truth import GRID_HEADINGS, fine_reference
from rljc_jax.experiments import compare_report, usage
from rljc_jax.experiments import learners as L
from rljc_jax.experiments import train as T
from rljc_jax.experiments.compare_report import EVALUATION_ROWS, LEARNERS, plot, table
from rljc_jax.experiments.config import FOREST_CHOICES, TrainConfig
from rljc_jax.experiments.data_scaling import PERCEPTS, closed_loop_of, datasets, load_finished
from rljc_jax.io import write_json

__all__ = ["LEARNERS", "run", "plot", "main", "table"]

PROG = "rljc compare"
DESCRIPTION = (
    "Compare every learner of the maze on the same random interactions and the same "
    "closed-loop evaluation: the paper's RLJC, the RLJC forest, the forest refined by "
    "closed-loop rounds, FQI + Extra-Trees, RLVC, and the random and reference policies that "
    "fix the normalized score's 0 and 1. Each run is appended to OUT/results.json as it "
    "finishes; OUT/table.md, OUT/score.png and OUT/size.png summarize them. With --report, "
    "nothing is fitted: the table and plots are made from earlier results files."
)
RUN_FILES = ("results.json", "table.md", "score.png", "size.png")
"""The files of a comparison in its output folder."""


class _Task:
    """The maze, the sensor and the reference maps shared by every run."""

    def __init__(self, base: TrainConfig):
        self.base = base
        self.params = get_maze(base.maze)
        _, _, self.sense = T.build_sensor(base)
        self.positions, self.is_exit = T.value_grid(base, self.params)
        ref = fine_reference(self.params, grid=base.reference_grid, gamma=base.gamma)
        self.reference_map = np.asarray(ref.value_at(self.positions)).reshape(self.is_exit.shape)

    def score(self, cfg, model, percepts: str, to_heading=T.rljc_heading) -> dict:
        policy, values = closed_loop_of(model, percepts, self.sense, to_heading)
        return T.score(cfg, self.params, policy, values(self.positions, self.base.value_grid),
                       self.reference_map, self.is_exit)[0]  # fmt: skip

    def transitions(self, percepts: str, *moves) -> rj.Transitions:
        """``moves`` (pos, action, reward, next_pos, done) seen through ``percepts``."""
        if percepts == "visual":
            return T.sensed_transitions(self.sense, *moves)
        return T.real_transitions(*moves)


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _row(learner, percepts, n, seed, scores, seconds, model=None) -> dict:
    row = {"learner": learner, "percepts": percepts, "n": int(n), "seed": int(seed)}
    row.update({k: scores.get(k) for k in ("normalized_score", "success_rate", "mean_return",
                                           "value_correlation", "policy_agreement")})  # fmt: skip
    row["seconds"] = round(float(seconds), 2)
    row["leaves"] = None if model is None else int(model.n_leaves)
    row["bytes"] = None if model is None else int(model.nbytes)
    return row


def run_learner(task: _Task, cfg: TrainConfig, learner: str, percepts: str, data, n: int,
                rounds: int) -> dict:  # fmt: skip
    """Fit and score one learner on one database; a ``results.json`` row."""
    seed = cfg.seed
    if learner in EVALUATION_ROWS:  # not learners: the evaluation's own baselines (cached)
        rnd, ref = baselines(task.params, cfg.n_eval_starts, cfg.horizon, seed, cfg.gamma,
                             cfg.reference)  # fmt: skip
        stats = rnd if learner == "random" else ref
        scores = {"normalized_score": 0.0 if learner == "random" else 1.0,
                  "success_rate": stats.success_rate, "mean_return": stats.J}  # fmt: skip
        return _row(learner, percepts, n, seed, scores, 0.0)
    entry = L.get(learner, L.names("compare"))
    fit_task = L.Task(cfg.rljc_config(), [0.0], [360.0], run=cfg, env=task, percepts=percepts,
                      budget=n, rounds=rounds, n_actions=len(GRID_HEADINGS))  # fmt: skip
    t0 = time.perf_counter()
    to_heading = T.rljc_heading
    if entry.discrete_actions:  # its own data: the 4 headings of rljc train's RLVC
        moves = collect_discrete(T.data_keys(seed)[1], task.params, n, GRID_HEADINGS)
        data, to_heading = task.transitions(percepts, *moves), T.rlvc_heading
    model = entry.fit(data, fit_task)
    seconds = time.perf_counter() - t0
    scores = task.score(cfg, model, percepts, to_heading)
    return _row(learner, percepts, n, seed, scores, seconds, model)


def _settings(base: TrainConfig, rounds: int) -> dict:
    d = {k: v for k, v in base.flat().items() if k not in ("n_interactions", "seed", "out",
                                                          "resume", "overwrite",
                                                          "compile_cache",
                                                          "forest_workers")}  # fmt: skip
    return {**d, "refine_rounds": rounds}


def run(sizes, percepts=PERCEPTS, seeds=(0,), learners=LEARNERS, out="out/compare",
        resume: bool = False, base: TrainConfig | None = None, rounds: int = 3,
        overwrite: bool = False, compile_cache: bool = False) -> list[dict]:  # fmt: skip
    """Every (seed, size, percepts, learner) run, appended to ``out/results.json``.

    Refuses (``usage.UsageError``, before writing anything) bad sizes, seeds, percepts,
    learners or rounds, an ``out`` it cannot write, a fresh comparison into a folder that
    holds another (unless ``overwrite``) and a ``resume`` of a file made with other settings.
    ``compile_cache``: keep compiled kernels on disk (``rljc_jax.cache``)."""
    for p in percepts:
        if p not in PERCEPTS:
            raise usage.UsageError(f"--percepts: unknown percepts {p!r}; known {PERCEPTS}")
    for learner in learners:
        if learner not in LEARNERS:
            raise usage.UsageError(f"--learners: unknown learner {learner!r}; known {LEARNERS}")
    if not sizes or min(sizes) < 1:
        raise usage.UsageError(f"--sizes must be positive interaction counts, got {list(sizes)}")
    if not seeds or not all(0 <= s < usage.SEED_LIMIT for s in seeds):
        raise usage.UsageError(f"--seeds must lie in [0, 2**32), got {list(seeds)}")
    if rounds < 1:
        raise usage.UsageError(f"--rounds must be >= 1, got {rounds}")
    L.check_extras(learners)
    sizes, seeds = list(dict.fromkeys(sizes)), list(dict.fromkeys(seeds))
    base = TrainConfig() if base is None else base
    folder = usage.check_out(out)
    path = folder / "results.json"
    settings = _settings(base, rounds)
    rows = load_finished(path, settings, _settings(TrainConfig(), rounds)) if resume else []
    if not resume:
        usage.check_fresh(folder, RUN_FILES, overwrite, resumable=True)
    folder = usage.make_out(folder, RUN_FILES, overwrite)
    if compile_cache:
        enable_compilation_cache()
    done = {(r["learner"], r["percepts"], r["n"], r["seed"]) for r in rows}
    task = _Task(base)
    for seed in seeds:
        for n in sizes:
            cfg = base.replace(n_interactions=n, seed=seed)
            todo = [(p, x) for p in percepts for x in learners if (x, p, n, seed) not in done]
            if not todo:
                continue
            data = datasets(cfg, task.params, task.sense, n, seed)
            for p, learner in todo:
                row = run_learner(task, cfg, learner, p, data[p], n, rounds)
                rows.append(row)
                write_json(path, {"settings": settings, "runs": rows})  # atomic, after each run
                print(f"{learner:>20} {p:8s} n {n:6d} seed {seed}: score "
                      f"{_num(row['normalized_score'])} success {_num(row['success_rate'])} "
                      f"corr {_num(row['value_correlation'])} leaves {row['leaves']} "
                      f"({row['seconds']:.1f} s)", flush=True)  # fmt: skip
            release_compiled(if_above=0.5)  # a long sweep must not run out of mappings
    plot(rows, folder)
    (folder / "table.md").write_text(table(rows))
    return rows


def parser() -> usage.Parser:
    """The options of ``rljc compare``."""
    p = usage.Parser(PROG, DESCRIPTION)
    d = TrainConfig()
    p.add_argument(
        "--sizes",
        type=usage.integer(1),
        nargs="+",
        default=[10000, 40000],
        metavar="N",
        help="interaction budgets, one run of each per learner",
    )
    p.add_argument(
        "--percepts",
        nargs="+",
        default=list(PERCEPTS),
        choices=PERCEPTS,
        metavar="KIND",
        help="percept kinds (default: both, visual and position)",
    )
    p.add_argument("--seeds", type=usage.seed, nargs="+", default=[0, 1, 2], metavar="SEED",
                   help="data seeds")  # fmt: skip
    p.add_argument(
        "--learners",
        nargs="+",
        default=list(LEARNERS),
        choices=LEARNERS,
        metavar="LEARNER",
        help=f"learners to run (default: all of {', '.join(LEARNERS)})",
    )
    p.add_argument("--rounds", type=usage.integer(1), default=3,
                   help="refinement rounds of the refined forest")  # fmt: skip
    forest = p.add_argument_group("the forests (as rljc train's options of the same names)")
    forest.add_argument(
        "--round-epsilon",
        type=float,
        default=d.round_epsilon,
        help="epsilon of the refinement rounds' epsilon-greedy policy",
    )
    forest.add_argument("--forest-trees", type=int, default=d.forest_trees,
                        help="trees of the forests")  # fmt: skip
    forest.add_argument("--forest-iterations", type=int, default=d.forest_iterations,
                        help="FQI iterations of the re-grown forests")  # fmt: skip
    forest.add_argument("--forest-regrow-every", type=int, default=d.forest_regrow_every,
                        help="the re-grown forests' trees are re-grown every this many "
                             "iterations")  # fmt: skip
    forest.add_argument(
        "--forest-cuts",
        choices=FOREST_CHOICES["forest_cuts"],
        default=d.forest_cuts,
        help="threshold candidates of the forests' "
        "trees: 'best' (every partition) or 'random' (Extra-Trees' cuts)",
    )
    forest.add_argument(
        "--forest-self-loops",
        choices=FOREST_CHOICES["forest_self_loops"],
        default=d.forest_self_loops,
        help="how the forests value a blocked "
        "move: 'bootstrap' (r + gamma V(s)) or 'stay' (r / (1 - gamma))",
    )
    forest.add_argument("--forest-bootstrap", action=argparse.BooleanOptionalAction,
                        default=d.forest_bootstrap, help="each forest tree learns from a "
                        "bootstrap of the data (else from all of it)")  # fmt: skip
    forest.add_argument("--forest-alpha", type=float, default=d.forest_alpha,
                        help="t-test level of the forest trees' gate")  # fmt: skip
    forest.add_argument("--forest-min-leaf", type=int, default=d.forest_min_leaf,
                        help="smallest class the forest trees' gate keeps (default 2 "
                             "re-grown, 5 fixed-point)")  # fmt: skip
    forest.add_argument(
        "--forest-growth",
        choices=FOREST_CHOICES["forest_growth"],
        default=d.forest_growth,
        help="'regrown' (one FQI, every tree re-grown "
        "on its targets) or 'fixed-point' (each tree to its own fixed point)",
    )
    forest.add_argument("--extra-trees-trees", type=int, default=d.extra_trees_trees,
                        help="trees of FQI + Extra-Trees")  # fmt: skip
    forest.add_argument("--extra-trees-iterations", type=int, default=d.extra_trees_iterations,
                        help="FQI iterations of FQI + Extra-Trees")  # fmt: skip
    task = p.add_argument_group("the sensor and the evaluation")
    task.add_argument(
        "--window",
        type=int,
        default=d.window,
        help="side of the sensor's square window, in tapestry pixels",
    )
    task.add_argument("--n-eval-starts", type=int, default=d.n_eval_starts,
                      help="start positions of the closed-loop evaluation")  # fmt: skip
    task.add_argument("--horizon", type=int, default=d.horizon,
                      help="maximum moves per evaluation episode")  # fmt: skip
    task.add_argument(
        "--reference-grid",
        type=int,
        default=d.reference_grid,
        help="grid points per axis of the fine continuous reference",
    )
    task.add_argument("--value-grid", type=int, default=d.value_grid,
                      help="grid points per axis of the value correlation")  # fmt: skip
    usage.add_out_arguments(p, "out/compare", resume="skip the runs already in "
                            "OUT/results.json (made with the same settings)")  # fmt: skip
    p.add_argument("--report", nargs="+", metavar="FILE",
                   help="fit nothing: one table.md, score.png and size.png in --out from "
                        "these rljc compare results.json / rljc train metrics.json files "
                        "(FILE#learner,learner: only those learners), each run labelled with "
                        "its recipe (default: none, fit)")  # fmt: skip
    return p


def main(argv=None) -> int:
    """``rljc compare [options]``; returns the exit status (2: a refused command line, one
    line on stderr naming the flag)."""
    return usage.command(PROG, _main, argv)


def _main(argv) -> int:
    args = parser().parse_args(argv)
    usage.check_resume_overwrite(args)
    if args.report:
        rows = compare_report.report(args.report, args.out, overwrite=args.overwrite)
        print(f"{len(rows)} runs from {len(args.report)} files: wrote {args.out}/table.md, "
              f"score.png and size.png", flush=True)  # fmt: skip
        return 0
    base = TrainConfig(
        forest_trees=args.forest_trees, forest_iterations=args.forest_iterations,
        forest_regrow_every=args.forest_regrow_every, round_epsilon=args.round_epsilon,
        forest_cuts=args.forest_cuts, forest_bootstrap=args.forest_bootstrap,
        forest_alpha=args.forest_alpha, forest_min_leaf=args.forest_min_leaf,
        forest_growth=args.forest_growth, forest_self_loops=args.forest_self_loops,
        extra_trees_trees=args.extra_trees_trees,
        extra_trees_iterations=args.extra_trees_iterations, n_eval_starts=args.n_eval_starts,
        horizon=args.horizon, reference_grid=args.reference_grid, value_grid=args.value_grid,
        window=args.window,
    )  # fmt: skip
    run(args.sizes, args.percepts, args.seeds, args.learners, Path(args.out), args.resume, base,
        args.rounds, overwrite=args.overwrite, compile_cache=True)  # fmt: skip
    print(f"wrote {args.out}/results.json, table.md, score.png and size.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
