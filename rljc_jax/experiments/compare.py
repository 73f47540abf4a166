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
..., "runs": [...]}``) as it finishes; ``--resume`` skips the runs already there. Two plots:
``score.png`` (score against interactions) and ``size.png`` (score against the model's
leaves), one line per learner, one panel per percept kind.

Usage::

    rljc compare --sizes 10000 40000 --percepts position visual --seeds 0 1 2 --out out/compare
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import rljc_jax as rj
from rljc_jax.cache import enable_compilation_cache, release_compiled
from rljc_jax.envs import collect_discrete, collect_policy, get_maze
from rljc_jax.envs.maze.evaluate import baselines
from rljc_jax.envs.maze.ground_truth import GRID_HEADINGS, fine_reference
from rljc_jax.experiments import compare_report
from rljc_jax.experiments import refine as refinement
from rljc_jax.experiments import train as T
from rljc_jax.experiments.compare_report import LEARNERS, plot, table
from rljc_jax.experiments.config import FOREST_CHOICES, TrainConfig
from rljc_jax.experiments.data_scaling import PERCEPTS, _load, closed_loop_of, datasets
from rljc_jax.io import check_writable, write_json

__all__ = ["LEARNERS", "run", "plot", "main", "table"]

PROG = "rljc compare"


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


def _refined(task: _Task, cfg: TrainConfig, percepts: str, n: int, rounds: int):
    """The forest on ``n // (rounds + 1)`` random interactions, refined to ``n`` in total."""
    n0 = max(1, n // (rounds + 1))
    data = datasets(cfg, task.params, task.sense, n0, cfg.seed)[percepts]
    forest = refinement.fit_forest(cfg, data, label=f"{percepts} refined forest")
    for r in range(1, rounds + 1):
        size = (n - data.n) // (rounds + 1 - r)  # the rounds end at n exactly
        policy, _ = closed_loop_of(forest, percepts, task.sense)
        t = collect_policy(refinement.round_key(cfg.seed, r), task.params, policy, size,
                           cfg.round_epsilon)  # fmt: skip
        data = refinement.concat_transitions(data, task.transitions(percepts, *t))
        forest = refinement.fit_forest(cfg, data, label=f"{percepts} round {r}")
    return forest


def run_learner(task: _Task, cfg: TrainConfig, learner: str, percepts: str, data, n: int,
                rounds: int) -> dict:  # fmt: skip
    """Fit and score one learner on one database; a ``results.json`` row."""
    seed = cfg.seed
    if learner in ("random", "reference"):  # the evaluation's own baselines (cached)
        rnd, ref = baselines(task.params, cfg.n_eval_starts, cfg.horizon, seed, cfg.gamma,
                             cfg.reference)  # fmt: skip
        stats = rnd if learner == "random" else ref
        scores = {"normalized_score": 0.0 if learner == "random" else 1.0,
                  "success_rate": stats.success_rate, "mean_return": stats.J}  # fmt: skip
        return _row(learner, percepts, n, seed, scores, 0.0)
    t0 = time.perf_counter()
    to_heading = T.rljc_heading
    if learner == "rljc-paper":
        model = rj.fit(data, cfg.rljc_config(), action_low=[0.0], action_high=[360.0])
    elif learner == "rljc-forest":
        model = refinement.fit_forest(cfg, data, label=f"{percepts} forest")
    elif learner == "rljc-forest-refined":
        model = _refined(task, cfg, percepts, n, rounds)
    elif learner == "fqi-extra-trees":
        model = refinement.fit_extra_trees(cfg, data)
    elif learner == "rlvc":
        moves = collect_discrete(T.data_keys(seed)[1], task.params, n, GRID_HEADINGS)
        model = rj.fit_rlvc(task.transitions(percepts, *moves), len(GRID_HEADINGS),
                            cfg.rljc_config())  # fmt: skip
        to_heading = T.rlvc_heading
    else:
        raise ValueError(f"unknown learner {learner!r}; known {LEARNERS}")
    seconds = time.perf_counter() - t0
    scores = task.score(cfg, model, percepts, to_heading)
    return _row(learner, percepts, n, seed, scores, seconds, model)


def _settings(base: TrainConfig, rounds: int) -> dict:
    d = {k: v for k, v in base.flat().items() if k not in ("n_interactions", "seed", "out",
                                                          "resume", "compile_cache",
                                                          "forest_workers")}  # fmt: skip
    return {**d, "refine_rounds": rounds}


def run(sizes, percepts=PERCEPTS, seeds=(0,), learners=LEARNERS, out="out/compare",
        resume: bool = False, base: TrainConfig | None = None,
        rounds: int = 3) -> list[dict]:  # fmt: skip
    """Every (seed, size, percepts, learner) run, appended to ``out/results.json``."""
    for p in percepts:
        if p not in PERCEPTS:
            raise ValueError(f"unknown percepts {p!r}; known {PERCEPTS}")
    for learner in learners:
        if learner not in LEARNERS:
            raise ValueError(f"unknown learner {learner!r}; known {LEARNERS}")
    if not sizes or min(sizes) < 1:
        raise ValueError(f"sizes must be positive interaction counts, got {sizes}")
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    base = TrainConfig() if base is None else base
    folder = check_writable(out)
    path = folder / "results.json"
    settings = _settings(base, rounds)
    rows = _load(path, settings, _settings(TrainConfig(), rounds)) if resume else []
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10000, 40000])
    p.add_argument("--percepts", nargs="+", default=list(PERCEPTS), choices=PERCEPTS)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    p.add_argument("--rounds", type=int, default=3, help="refinement rounds of the refined forest")
    p.add_argument("--round-epsilon", type=float, default=0.2)
    p.add_argument("--forest-trees", type=int, default=TrainConfig.forest_trees)
    p.add_argument("--forest-iterations", type=int, default=TrainConfig.forest_iterations)
    p.add_argument("--forest-regrow-every", type=int, default=TrainConfig.forest_regrow_every)
    for name in ("forest_cuts", "forest_targets", "forest_self_loops"):
        p.add_argument("--" + name.replace("_", "-"), choices=FOREST_CHOICES[name],
                       default=getattr(TrainConfig, name))  # fmt: skip
    p.add_argument("--forest-bootstrap", action=argparse.BooleanOptionalAction,
                   default=TrainConfig.forest_bootstrap)  # fmt: skip
    p.add_argument("--forest-alpha", type=float, default=TrainConfig.forest_alpha)
    p.add_argument("--forest-min-leaf", type=int, default=TrainConfig.forest_min_leaf,
                   help="default 2 re-grown, 5 fixed-point")  # fmt: skip
    p.add_argument("--forest-growth", choices=FOREST_CHOICES["forest_growth"],
                   default=TrainConfig.forest_growth)  # fmt: skip
    p.add_argument("--extra-trees-trees", type=int, default=50)
    p.add_argument("--extra-trees-iterations", type=int, default=50)
    p.add_argument(
        "--window",
        type=int,
        default=TrainConfig.window,
        help="the visual sensor's window side in pixels",
    )
    p.add_argument("--n-eval-starts", type=int, default=1000)
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--reference-grid", type=int, default=100)
    p.add_argument("--value-grid", type=int, default=50)
    p.add_argument("--resume", action="store_true", help="skip the runs already in results.json")
    p.add_argument("--out", default="out/compare", help="output folder")
    p.add_argument("--report", nargs="+", metavar="FILE",
                   help="fit nothing: one table.md, score.png and size.png in --out from "
                        "these rljc compare results.json / rljc train metrics.json files "
                        "(FILE#learner,learner: only those learners), each run labelled with "
                        "its recipe (rljc_jax.experiments.compare_report)")  # fmt: skip
    args = p.parse_args(argv)
    if args.report:
        try:
            rows = compare_report.report(args.report, args.out)
        except ValueError as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            return 2
        print(f"{len(rows)} runs from {len(args.report)} files: wrote {args.out}/table.md, "
              f"score.png and size.png", flush=True)  # fmt: skip
        return 0
    try:
        base = TrainConfig(
            forest_trees=args.forest_trees, forest_iterations=args.forest_iterations,
            forest_regrow_every=args.forest_regrow_every, round_epsilon=args.round_epsilon,
            forest_cuts=args.forest_cuts, forest_bootstrap=args.forest_bootstrap,
            forest_alpha=args.forest_alpha, forest_min_leaf=args.forest_min_leaf,
            forest_growth=args.forest_growth, forest_targets=args.forest_targets,
            forest_self_loops=args.forest_self_loops,
            extra_trees_trees=args.extra_trees_trees,
            extra_trees_iterations=args.extra_trees_iterations, n_eval_starts=args.n_eval_starts,
            horizon=args.horizon, reference_grid=args.reference_grid, value_grid=args.value_grid,
            window=args.window,
        )  # fmt: skip
        enable_compilation_cache()
        run(args.sizes, args.percepts, args.seeds, args.learners, args.out, args.resume, base,
            args.rounds)  # fmt: skip
    except (ValueError, ImportError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}/results.json, table.md, score.png and size.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
