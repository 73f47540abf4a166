"""``rljc data-scaling``: how many interactions does the visual maze need? RLJC's closed-loop
quality against the size of the database, with the visual percepts and with an oracle percept
that removes perceptual aliasing (the true position ``(x, y)`` as two real components, split by
``x < t`` tests).

Both learners see the same random interactions (same positions, headings and outcomes); only
the percept differs. Where the two curves coincide, the statistics of the splits (interactions
per joint class, the t-test) limit the policy; where the position curve pulls away, percepts
that fail to tell apart two places (the two sides of a glass wall) do.

Every run is scored like ``rljc train`` (normalized score, success rate, value correlation
against the fine reference). Results are appended to ``results.json`` (``{"settings": ...,
"runs": [...]}``) after every run, so an interrupted sweep loses at most the run in progress, and
``--resume`` skips the runs already there (and refuses a file made with other settings); a
fresh sweep into a folder that holds another is refused unless ``--overwrite``.
``scaling.png`` plots score and success against the number of interactions.

Usage::

    rljc data-scaling --sizes 10000 40000 --percepts visual position --seeds 0 \\
        --out out/data_scaling
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import numpy as np

import rljc_jax as rj
from rljc_jax.cache import enable_compilation_cache, release_compiled
from rljc_jax.envs import get_maze
from rljc_jax.envs.maze import collect_random
from rljc_jax.experiments import train as T
from rljc_jax.experiments import usage
from rljc_jax.experiments.config import TrainConfig
from rljc_jax.io import write_json

__all__ = ["PERCEPTS", "Result", "datasets", "closed_loop_of", "run_one", "run", "plot", "main"]

PROG = "rljc data-scaling"
DESCRIPTION = (
    "Measure how RLJC's closed-loop quality on the visual maze grows with the number of random "
    "interactions, with the visual percepts and with the true position as an oracle percept "
    "that removes perceptual aliasing. Each run is appended to OUT/results.json as it "
    "finishes, and OUT/scaling.png plots score and success against the interactions."
)
PERCEPTS = ("visual", "position")
RUN_FILES = ("results.json", "scaling.png")
"""The files of a sweep in its output folder."""


@dataclass
class Result:
    percepts: str
    n: int
    seed: int
    joint_classes: int
    percept_tests: int
    action_tests: int
    iterations: int
    fit_seconds: float
    normalized_score: float | None
    success_rate: float | None
    value_correlation: float | None


def datasets(cfg: TrainConfig, params, sense, n: int, seed: int) -> dict[str, rj.Transitions]:
    """The same ``n`` random interactions seen through the sensor and as positions."""
    rt = collect_random(T.data_keys(seed)[0], params, n)  # the RLJC data of ``rljc train``
    visual = T.sensed_transitions(sense, *rt)
    return {"visual": visual, "position": T.real_transitions(*rt)}


def closed_loop_of(model, percepts: str, sense, to_heading=T.rljc_heading):
    """``(policy, values)``: the jitted ``positions -> headings`` of ``model`` seen through
    ``percepts``, and ``values(positions, g) -> float32[g, g]`` its V at those positions."""
    policy_fn, value_fn = model.policy_fn(), model.value_fn()
    if percepts == "visual":
        return T.closed_loop(policy_fn, sense, to_heading), (
            lambda pos, g: T.learnt_values(value_fn, sense, pos, g)
        )
    policy = jax.jit(lambda pos: to_heading(policy_fn(None, pos)))
    values = jax.jit(value_fn)
    return policy, (lambda pos, g: np.asarray(values(None, pos)).reshape(g, g))


def run_one(cfg: TrainConfig, data: rj.Transitions, percepts: str, sense, params) -> Result:
    """Fit one database with ``cfg``'s engine settings and score it in closed loop."""
    t = time.perf_counter()
    model = rj.fit(data, cfg.rljc_config(), action_low=[0.0], action_high=[360.0])
    seconds = time.perf_counter() - t
    policy, values = closed_loop_of(model, percepts, sense)
    positions, is_exit, _, reference_map = T.reference_values(cfg, params)
    scores, _ = T.score(cfg, params, policy, values(positions, cfg.value_grid), reference_map,
                        is_exit)  # fmt: skip
    return Result(
        percepts=percepts,
        n=data.n,
        seed=cfg.seed,
        joint_classes=model.n_leaves,
        percept_tests=model.n_percept_tests,
        action_tests=model.n_action_tests,
        iterations=len(model.history),
        fit_seconds=round(seconds, 2),
        normalized_score=scores["normalized_score"],
        success_rate=scores["success_rate"],
        value_correlation=scores["value_correlation"],
    )


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"  # None: NaN (e.g. a constant value map)


def _settings(base: TrainConfig) -> dict:
    """The settings every run of a sweep shares (``n`` and ``seed`` vary per run)."""
    d = base.result_fields()
    for name in ("n_interactions", "seed"):
        d.pop(name)
    return {**d, "n_eval_starts": base.n_eval_starts, "horizon": base.horizon,
            "reference_grid": base.reference_grid, "value_grid": base.value_grid}  # fmt: skip


def load_finished(path: Path, settings: dict, defaults: dict | None = None) -> list[dict]:
    """The finished runs of an earlier sweep with the same settings (else ValueError). A
    setting the file lacks (written before it existed) counts as its value in ``defaults``."""
    if not path.exists():
        return []
    try:
        saved = json.loads(path.read_text())
        runs, old = saved["runs"], saved.get("settings", {})
        old.items()
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise usage.UsageError(f"--resume: {path} is not a results file ({e})") from None
    # a retired setting at this version's value, or a key the file lacks, is no difference
    diff = T.settings_diff({**(defaults or {}), **old}, settings, {})
    if diff:
        raise usage.UsageError(f"--resume: {path} was made with other settings (file / now): "
                               f"{diff}")  # fmt: skip
    return runs


def run(sizes, percepts=PERCEPTS, seeds=(0,), out="out/data_scaling", resume: bool = False,
        base: TrainConfig | None = None, overwrite: bool = False,
        compile_cache: bool = False) -> list[Result]:  # fmt: skip
    """Every (size, seed, percepts) run; results appended to ``out/results.json`` as they come.

    Refuses (``usage.UsageError``, before writing anything) bad sizes, seeds or percepts, an
    ``out`` it cannot write, a fresh sweep into a folder that holds another (unless
    ``overwrite``) and a ``resume`` of a file made with other settings. ``compile_cache``:
    keep compiled kernels on disk (``rljc_jax.cache``)."""
    for p in percepts:
        if p not in PERCEPTS:
            raise usage.UsageError(f"--percepts: unknown percepts {p!r}; known {PERCEPTS}")
    if not sizes or min(sizes) < 1:
        raise usage.UsageError(f"--sizes must be positive interaction counts, got {list(sizes)}")
    if not seeds or not all(0 <= s < usage.SEED_LIMIT for s in seeds):
        raise usage.UsageError(f"--seeds must lie in [0, 2**32), got {list(seeds)}")
    sizes, seeds = list(dict.fromkeys(sizes)), list(dict.fromkeys(seeds))
    if base is None:
        base = TrainConfig(rljc=rj.RLJCConfig(max_leaves=16384, max_iterations=400))
    folder = usage.check_out(out)
    path = folder / "results.json"
    settings = _settings(base)
    rows = load_finished(path, settings) if resume else []
    if not resume:
        usage.check_fresh(folder, RUN_FILES, overwrite, resumable=True)
    folder = usage.make_out(folder, RUN_FILES, overwrite)
    if compile_cache:
        enable_compilation_cache()
    done = {(r["percepts"], r["n"], r["seed"]) for r in rows}
    params = get_maze(base.maze)
    _, _, sense = T.build_sensor(base)
    results = [Result(**r) for r in rows]
    for seed in seeds:
        for n in sizes:
            todo = [p for p in percepts if (p, n, seed) not in done]
            if not todo:
                continue
            cfg = base.replace(n_interactions=n, seed=seed)
            data = datasets(cfg, params, sense, n, seed)
            for p in todo:
                r = run_one(cfg, data[p], p, sense, params)
                results.append(r)
                rows.append(asdict(r))
                # atomic: an interruption keeps the finished runs
                write_json(path, {"settings": settings, "runs": rows})
                print(f"{p:8s} n {n:7d} seed {seed}  classes {r.joint_classes:5d}  "
                      f"k {r.iterations:3d}  fit {r.fit_seconds:7.1f} s  "
                      f"score {_fmt(r.normalized_score)}  success {_fmt(r.success_rate)}  "
                      f"corr {_fmt(r.value_correlation)}", flush=True)  # fmt: skip
            release_compiled(if_above=0.5)  # a long sweep must not run out of mappings
    plot(results, folder / "scaling.png")
    return results


def _num(x) -> float:
    return np.nan if x is None else float(x)


def plot(results: list[Result], path=None):
    """Normalized score and success rate against interactions, one line per percept kind."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, target in ((axes[0], "normalized_score", 0.9), (axes[1], "success_rate", 0.95)):
        for p in PERCEPTS:
            rs = [r for r in results if r.percepts == p]
            sizes = sorted({r.n for r in rs})
            if not sizes:
                continue
            mean = [np.nanmean([_num(getattr(r, key)) for r in rs if r.n == n]) for n in sizes]
            ax.plot(sizes, mean, "o-", label=f"{p} percepts")
            for r in rs:
                ax.plot(r.n, _num(getattr(r, key)), ".", color="grey", alpha=0.5)
        ax.axhline(target, ls="--", color="k", lw=0.8, label=f"target {target}")
        ax.set_xscale("log")
        ax.set_xlabel("random interactions")
        ax.set_title(key.replace("_", " "))
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


def parser() -> usage.Parser:
    """The options of ``rljc data-scaling``."""
    p = usage.Parser(PROG, DESCRIPTION)
    p.add_argument("--sizes", type=usage.integer(1), nargs="+", default=[10000, 20000, 40000],
                   metavar="N", help="random interactions of each run")  # fmt: skip
    p.add_argument(
        "--percepts",
        nargs="+",
        default=list(PERCEPTS),
        choices=PERCEPTS,
        metavar="KIND",
        help="percept kinds (default: both, visual and position)",
    )
    p.add_argument("--seeds", type=usage.seed, nargs="+", default=[0], metavar="SEED",
                   help="data seeds, one run of each size and percept kind per seed")  # fmt: skip
    p.add_argument("--window", type=int, default=TrainConfig.window,
                   help="side of the sensor's square window, in tapestry pixels (visual "
                        "percepts)")  # fmt: skip
    p.add_argument(
        "--max-leaves",
        type=int,
        default=16384,
        help="growth stops before a tree would exceed this many joint classes",
    )
    p.add_argument("--n-eval-starts", type=int, default=TrainConfig.n_eval_starts,
                   help="start positions of the closed-loop evaluation")  # fmt: skip
    usage.add_out_arguments(p, "out/data_scaling", resume="skip the runs already in "
                            "OUT/results.json (made with the same settings)")  # fmt: skip
    return p


def main(argv=None) -> int:
    """``rljc data-scaling [options]``; returns the exit status (2: a refused command line)."""
    return usage.command(PROG, _main, argv)


def _main(argv) -> int:
    args = parser().parse_args(argv)
    usage.check_resume_overwrite(args)
    engine = rj.RLJCConfig(max_leaves=args.max_leaves, max_iterations=400)
    base = TrainConfig(window=args.window, n_eval_starts=args.n_eval_starts, rljc=engine)
    run(args.sizes, args.percepts, args.seeds, args.out, args.resume, base,
        overwrite=args.overwrite, compile_cache=True)  # fmt: skip
    print(f"wrote {args.out}/results.json and {args.out}/scaling.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
