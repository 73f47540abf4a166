"""``rljc gym``: every learner on a Gymnasium task, fitted on the same data and scored in the
real environment.

For each data seed and size ``n``, ``n`` interactions with uniform random actions are collected
once (``rljc_jax.envs.gym.collect``: the observation as real percepts, a truncation not
terminal; with ``--starts uniform`` each interaction is one step from a state drawn uniformly
from the task's state box, which covers a sparse reward such as ``MountainCarContinuous-v0``'s
goal); every learner fits them and its greedy policy is scored over ``--episodes`` episodes of
the task (``envs.gym.evaluate``, the same reset seeds for every learner and data seed:
``--eval-seed``). Each run appends a row (env, learner, n, seed, the collection's starts, the
undiscounted return's mean and standard deviation over the episodes, the success rate where
the task reports one, fit seconds, the model's size and bytes) to ``results.json``
(``{"settings": ..., "runs": [...]}``) as it finishes; ``--resume`` skips the rows already
there (and refuses a file made with other settings, ``--starts`` among them); a fresh run into
a folder that holds another is refused unless ``--overwrite``. ``return.png`` plots the mean
return against the interactions, one line per learner.

The learners are those of :mod:`rljc_jax.experiments.learners` that take real percepts and
continuous actions; ``rljc-forest`` is fitted with the forest's recipe for real-valued
percepts, with leaves of one (``rj.fit_forest(data, FOREST_CONFIG.replace(alpha=0.9,
min_leaf_size=1), 30, cuts="random", bootstrap=False, self_loops="stay")``; leaves of 2 gave
-210.5 against -183.6 on Pendulum-v1 and 85.1 against 93.3 on InvertedPendulum-v5,
``docs/studies/gym.md``).

``rljc-forest-refined`` is the closed-loop one: of a run's ``n`` interactions it takes the
first ``n // (rounds + 1)`` random ones, fits the forest's recipe, and each of ``--rounds``
rounds collects as many along episodes from the task's reset states with the forest's
epsilon-greedy policy (``--round-epsilon``) and fits the forest again on all of them
(:func:`round_data`): ``n`` interactions in all, as the others' rows.

``--percepts pixels`` gives the learners the task's rendered frames instead of its observation:
for each data seed a vocabulary of SIFT features is learnt from ``--frames`` frames of random
play (``rljc_jax.envs.gym.pixel_sensor``, each frame resized to ``--frame-size`` pixels), and
every percept is the ids of the visual words its frame shows, the paper's visual percepts
(``--frame-history 2``: and, as other words, those of the frame before it, so that a motion
is seen). The
RLJC learners take them (``rljc``, ``rljc-bagged``, ``rljc-forest``); the baselines need real
percepts and are refused, as are uniform starts (a frame is rendered along an episode).

Usage::

    rljc gym --env Pendulum-v1 --learners rljc-forest fqi-extra-trees --sizes 10000 40000 \\
        --seeds 0 1 2 --out out/gym_pendulum
    rljc gym --env MountainCarContinuous-v0 --starts uniform --sizes 10000 --seeds 0 1 2 \\
        --out out/gym_mountain_car
    rljc gym --env InvertedPendulum-v5 --sizes 10000 --seeds 0 1 2 --out out/gym_invpend
    rljc gym --env Pendulum-v1 --percepts pixels --learners rljc-forest --sizes 10000 \\
        --seeds 0 1 2 --out out/gym_pendulum_pixels
    rljc gym --env Reacher-v5 --gamma 0.9 --learners fqi-extra-trees --sizes 10000 --seeds 0 1 2 \\
        --out out/gym_reacher

(On Reacher-v5's two action components the forest's fit is too slow for 10k interactions on a
CPU as yet: its max over two components is not the planned one; ``docs/studies/gym.md``.)
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import rljc_jax as rj
from rljc_jax.cache import enable_compilation_cache, release_compiled
from rljc_jax.envs import gym as rg
from rljc_jax.experiments import learners as L
from rljc_jax.experiments import usage
from rljc_jax.experiments.data_scaling import load_finished
from rljc_jax.io import write_json

__all__ = ["LEARNERS", "DEFAULTS", "learner", "run_one", "run", "plot", "parser", "main"]

PROG = "rljc gym"
DESCRIPTION = (
    "Fit every learner on the same random interactions with a Gymnasium task and score its "
    "greedy policy in the real environment. Each run is appended to OUT/results.json as it "
    "finishes, and OUT/return.png plots the mean return against the interactions."
)
RUN_FILES = ("results.json", "return.png")
"""The files of a run in its output folder."""

LEARNERS = L.names("gym")
"""The learners ``rljc gym`` offers (the registry's that take real percepts and continuous
actions), in the order of its tables."""

DEFAULTS = {
    "gamma": 0.95,
    "episodes": 20,
    "eval_seed": 1000,
    "horizon": None,
    "episode_steps": None,
    "num_envs": 8,
    "starts": "reset",
    "percepts": "state",
    "frames": 64,
    "frame_size": 64,
    "frame_history": 1,
    "frame_cells": 1,
    "forest_trees": 30,
    "forest_iterations": 40,
    "forest_cuts": "random",
    "forest_self_loops": "stay",
    "forest_bootstrap": False,
    "forest_alpha": 0.9,
    "forest_min_leaf": 1,
    "et_trees": 50,
    "et_iterations": 50,
    "et_actions": 41,
    "neural_iterations": 30,
    "nfq_samples": 64,
    "rounds": 1,
    "round_epsilon": 0.2,
}
"""The settings of a run (``et_actions``: the actions Extra-Trees' max samples; ``starts``:
``collect``'s, where each interaction starts; ``percepts``: ``"state"``, the observation, or
``"pixels"``, the visual words of the rendered frame, with a vocabulary learnt from ``frames``
frames of ``frame_size`` pixels a side; ``frame_history``: frames per pixel percept, 1 or 2,
the frame and the one before it, ``envs.gym.FrameSensor.history``; ``frame_cells``: a
feature in each of ``frame_cells**2`` places is a word of its own, ``FrameSensor.cells``;
``rounds``, ``round_epsilon``: ``rljc-forest-refined``'s closed-loop rounds and their
exploration, :func:`round_data`)."""
PERCEPTS = ("state", "pixels")
"""What ``--percepts`` takes."""
OLD_DEFAULTS = {
    "starts": "reset",
    "percepts": "state",
    "frame_history": 1,
    "frame_cells": 1,
    "rounds": 1,
    "round_epsilon": 0.2,
    "forest_min_leaf": 2,
}
"""What a results file from before a setting existed was made with."""


def learner(name: str) -> L.Learner:
    """The registry's entry of ``name`` (one of :data:`LEARNERS`; else ``ValueError``); the
    forest takes the recipe for real-valued percepts from :data:`DEFAULTS` (random cuts,
    self-loops valued as staying, every tree on all the data, the gate at alpha 0.9 with
    leaves of one)."""
    return L.get(name, LEARNERS)


def round_seed(seed: int, r: int) -> int:
    """The collection seed of refinement round ``r`` (1-based) of data seed ``seed``."""
    return int(np.random.SeedSequence([seed, r]).generate_state(1)[0])


def round_data(env: str, seed: int, settings: dict, sensor: rg.FrameSensor | None = None):
    """``rljc-forest-refined``'s collection: ``(model, n, r) -> Transitions``, ``n``
    interactions along episodes from the task's reset states (whatever ``starts`` the random
    data had: a round follows the policy) with ``model``'s greedy action, a uniform random
    one with probability ``round_epsilon``, seeded by :func:`round_seed`."""

    def collect(model, n: int, r: int) -> rj.Transitions:
        return rg.collect(
            env,
            n,
            round_seed(seed, r),
            model,
            epsilon=settings["round_epsilon"],
            num_envs=settings["num_envs"],
            episode_steps=settings["episode_steps"],
            sensor=sensor,
        )

    return collect


def run_one(env: str, name: str, data: rj.Transitions, seed: int, settings: dict,
            sensor: rg.FrameSensor | None = None) -> dict:  # fmt: skip
    """Fit learner ``name`` on ``data`` and score it on ``env`` (its percepts through
    ``sensor`` where the data are pixel percepts); a ``results.json`` row. The closed-loop
    learner (``rljc-forest-refined``) takes the first ``n // (rounds + 1)`` of ``data`` and
    collects the rest itself (:func:`round_data`): its row has as many interactions."""
    low, high = rg.action_box(env)
    task = L.Task(
        rj.RLJCConfig(gamma=settings["gamma"], seed=seed),
        low.tolist(),
        high.tolist(),
        settings,
        et_actions=(settings["et_actions"], settings["et_actions"]),
        env=round_data(env, seed, settings, sensor),
        rounds=settings["rounds"],
    )
    t = time.perf_counter()
    model = learner(name).fit(data, task)
    seconds = time.perf_counter() - t
    scores = rg.evaluate(
        model, env, settings["episodes"], settings["eval_seed"], settings["horizon"], sensor=sensor
    )
    return {
        "env": env,
        "learner": name,
        "n": data.n,
        "seed": seed,
        "starts": settings["starts"],
        "percepts": settings["percepts"],
        "return_mean": scores["return_mean"],
        "return_std": scores["return_std"],
        "success_rate": scores["success_rate"],
        "fit_seconds": round(seconds, 2),
        "size": int(model.n_leaves),
        "bytes": int(model.nbytes),
        "returns": scores["returns"],
    }


def _settings(env: str, settings: dict) -> dict:
    return {"env": env, **settings}


def run(
    env: str,
    learners: Sequence[str] = ("rljc-forest", "fqi-extra-trees"),
    sizes: Sequence[int] = (10000, 40000),
    seeds: Sequence[int] = (0,),
    out: str | Path = "out/gym",
    resume: bool = False,
    overwrite: bool = False,
    settings: dict | None = None,
    compile_cache: bool = False,
) -> list[dict]:
    """Every (seed, size, learner) run; rows appended to ``out/results.json`` as they come.

    Refuses (``usage.UsageError`` or ``ValueError``, before writing anything) an unknown
    learner, one whose extra is missing, bad sizes or seeds, a task ``rljc_jax.envs.gym``
    cannot use, an ``out`` it cannot write, a fresh run into a folder that holds another
    (unless ``overwrite``) and a ``resume`` of a file made with other settings. ``settings``:
    :data:`DEFAULTS`' keys to change."""
    unknown = sorted(set(settings or {}) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"rljc gym: unknown settings {unknown}; known {sorted(DEFAULTS)}")
    settings = {**DEFAULTS, **(settings or {})}
    if not learners:
        raise usage.UsageError("--learners: name at least one learner")
    for name in learners:
        if name not in LEARNERS:
            raise usage.UsageError(
                f"--learners: unknown learner {name!r}; known {', '.join(LEARNERS)}"
            )
    L.check_extras(learners)
    if not sizes or min(sizes) < 1:
        raise usage.UsageError(f"--sizes must be positive interaction counts, got {list(sizes)}")
    if not seeds or not all(0 <= s < usage.SEED_LIMIT for s in seeds):
        raise usage.UsageError(f"--seeds must lie in [0, 2**32), got {list(seeds)}")
    learners = list(dict.fromkeys(learners))
    sizes, seeds = list(dict.fromkeys(sizes)), list(dict.fromkeys(seeds))
    if settings["starts"] == "uniform" and settings["episode_steps"] is not None:
        raise usage.UsageError(
            "--episode-steps has no effect with --starts uniform (each interaction is one step)"
        )
    pixels = _check_percepts(learners, settings)
    # the task and its starts are ones rljc_jax.envs.gym takes (else one line naming them)
    rg.collect(env, 1, 0, starts=settings["starts"], num_envs=1)
    if pixels:  # ... and it renders frames
        rg.pixel_sensor(env, 0, frames=1, size=settings["frame_size"], num_envs=1)
    folder = usage.check_out(out)
    path = folder / "results.json"
    saved = _settings(env, settings)
    # a file from before --starts existed collected from reset states
    rows = load_finished(path, saved, OLD_DEFAULTS) if resume else []
    if not resume:
        usage.check_fresh(folder, RUN_FILES, overwrite, resumable=True)
    folder = usage.make_out(folder, RUN_FILES, overwrite)
    if compile_cache:
        enable_compilation_cache()
    # every row was made with these settings (load_finished refuses a file of others)
    done = {(r["learner"], r["n"], r["seed"]) for r in rows}
    for seed in seeds:
        sensor = None
        for n in sizes:
            todo = [name for name in learners if (name, n, seed) not in done]
            if not todo:
                continue
            if pixels and sensor is None:  # the seed's vocabulary, for all its sizes
                sensor = rg.pixel_sensor(
                    env,
                    seed,
                    frames=settings["frames"],
                    size=settings["frame_size"],
                    num_envs=settings["num_envs"],
                    episode_steps=settings["episode_steps"],
                    history=settings["frame_history"],
                    cells=settings["frame_cells"],
                )
                print(f"{env} seed {seed}: {sensor.vocab.size} visual words", flush=True)
            data = rg.collect(
                env,
                n,
                seed,
                num_envs=settings["num_envs"],
                episode_steps=settings["episode_steps"],
                sensor=sensor,
                starts=settings["starts"],
            )
            for name in todo:
                row = run_one(env, name, data, seed, settings, sensor)
                rows.append(row)
                write_json(path, {"settings": saved, "runs": rows})  # atomic
                success = row["success_rate"]
                print(
                    f"{env} {name:16s} n {n:7d} seed {seed}  return "
                    f"{row['return_mean']:9.1f} +- {row['return_std']:7.1f}"
                    f"{'' if success is None else f'  success {success:.2f}'}  "
                    f"fit {row['fit_seconds']:7.1f} s  size {row['size']}",
                    flush=True,
                )
            release_compiled(if_above=0.5)
    plot(rows, folder / "return.png")
    return rows


def _check_percepts(learners: Sequence[str], settings: dict) -> bool:
    """Whether the run takes pixel percepts; refuses (``usage.UsageError``) an unknown
    ``percepts``, and with pixels a learner of real percepts only or uniform starts."""
    if settings["percepts"] not in PERCEPTS:
        raise usage.UsageError(
            f"--percepts must be one of {', '.join(PERCEPTS)}, got {settings['percepts']!r}"
        )
    if settings["percepts"] != "pixels":
        return False
    real = [name for name in learners if L.LEARNERS[name].real_percepts]
    if real:
        raise usage.UsageError(
            f"--learners: {', '.join(real)} take real percepts only, not --percepts pixels "
            "(the RLJC learners take visual words)"
        )
    if settings["starts"] != "reset":
        raise usage.UsageError("--percepts pixels needs --starts reset (frames along episodes)")
    return True


def plot(rows: list[dict], path: str | Path | None = None):
    """The mean return (over seeds) against the interactions, one line per learner; each
    seed's return a grey dot."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name in dict.fromkeys(r["learner"] for r in rows):
        rs = [r for r in rows if r["learner"] == name]
        sizes = sorted({r["n"] for r in rs})
        mean = [np.mean([r["return_mean"] for r in rs if r["n"] == n]) for n in sizes]
        ax.plot(sizes, mean, "o-", label=name)
        ax.plot([r["n"] for r in rs], [r["return_mean"] for r in rs], ".", color="grey", alpha=0.5)
    envs = sorted({r["env"] for r in rows})
    starts = sorted({r.get("starts", "reset") for r in rows} - {"reset"})
    envs += [f"{s} starts" for s in starts]
    envs += sorted({r.get("percepts", "state") for r in rows} - {"state"})
    ax.set_xscale("log")
    ax.set_xlabel("interactions")
    ax.set_ylabel("mean undiscounted return")
    ax.set_title(", ".join(envs))
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return fig


def parser() -> usage.Parser:
    """The options of ``rljc gym``."""
    p = usage.Parser(PROG, DESCRIPTION, usage="%(prog)s --env ID [options]")
    p.add_argument(
        "--env",
        required=True,
        metavar="ID",
        help="the Gymnasium environment id (its action space a bounded Box)",
    )
    p.add_argument(
        "--learners",
        nargs="+",
        default=["rljc-forest", "fqi-extra-trees"],
        choices=LEARNERS,
        metavar="NAME",
        help="learners to run, of " + ", ".join(LEARNERS),
    )
    p.add_argument(
        "--sizes",
        type=usage.integer(1),
        nargs="+",
        default=[10000, 40000],
        metavar="N",
        help="random interactions of each run",
    )
    p.add_argument(
        "--seeds",
        type=usage.seed,
        nargs="+",
        default=[0],
        metavar="SEED",
        help="data seeds, one run of each size and learner per seed",
    )
    p.add_argument(
        "--episodes",
        type=usage.integer(1),
        default=DEFAULTS["episodes"],
        help="episodes of each evaluation",
    )
    p.add_argument(
        "--eval-seed",
        type=usage.seed,
        default=DEFAULTS["eval_seed"],
        help="the first reset seed of the evaluation episodes (the same for every run)",
    )
    p.add_argument(
        "--horizon",
        type=usage.integer(1),
        default=None,
        help="an evaluation episode's most steps (default: the task's time limit)",
    )
    p.add_argument(
        "--episode-steps",
        type=usage.integer(1),
        default=None,
        help="the collection's episodes end after this many steps (default: the "
        "task's time limit; 1: every interaction starts from a reset)",
    )
    p.add_argument(
        "--starts",
        choices=("reset", "uniform"),
        default=DEFAULTS["starts"],
        help="Where each collected interaction starts. reset: along the task's episodes from "
        "its reset states. uniform: each interaction is one step from a state drawn uniformly "
        "from the task's state box and set on the unwrapped environment, which covers a "
        "sparse reward; it takes " + " and ".join(rg.UNIFORM_STARTS) + ". reset is the default.",
    )
    p.add_argument(
        "--percepts",
        choices=PERCEPTS,
        default=DEFAULTS["percepts"],
        help="What the learners see. state: the task's observation. pixels: the visual words "
        "of its rendered frame (a SIFT vocabulary learnt from --frames frames of random play); "
        "the RLJC learners take them. state is the default.",
    )
    p.add_argument(
        "--frames",
        type=usage.integer(1),
        default=DEFAULTS["frames"],
        help="frames of random play the pixel percepts' vocabulary is learnt from",
    )
    p.add_argument(
        "--frame-size",
        type=usage.integer(16),
        default=DEFAULTS["frame_size"],
        help="pixels a side each frame is resized to before SIFT (at least 16)",
    )
    p.add_argument(
        "--frame-history",
        type=int,
        choices=(1, 2),
        default=DEFAULTS["frame_history"],
        help="frames per pixel percept: 1, the frame; 2, the frame and the one before it (its "
        "words as other words), so that a motion is seen",
    )
    p.add_argument(
        "--frame-cells",
        type=usage.integer(1),
        default=DEFAULTS["frame_cells"],
        help="a feature seen in each cell of a CELLS x CELLS grid over the frame is a word of "
        "its own (1: anywhere, the paper's words), so that a part's place shows",
    )
    p.add_argument(
        "--gamma",
        type=usage.number(0.0, 1.0),
        default=DEFAULTS["gamma"],
        help="every learner's discount, in [0, 1)",
    )
    p.add_argument(
        "--forest-trees",
        type=usage.integer(1),
        default=DEFAULTS["forest_trees"],
        help="trees of rljc-forest and rljc-bagged",
    )
    p.add_argument(
        "--forest-iterations",
        type=usage.integer(1),
        default=DEFAULTS["forest_iterations"],
        help="FQI iterations of rljc-forest",
    )
    p.add_argument(
        "--forest-alpha",
        type=usage.number(0.0, 1.0, low_open=True),
        default=DEFAULTS["forest_alpha"],
        help="t-test level of the forest trees' gate (rljc-forest, rljc-forest-refined)",
    )
    p.add_argument(
        "--forest-min-leaf",
        type=usage.integer(1),
        default=DEFAULTS["forest_min_leaf"],
        help="smallest class the forest trees' gate keeps (rljc-forest, rljc-forest-refined)",
    )
    p.add_argument(
        "--rounds",
        type=usage.integer(1),
        default=DEFAULTS["rounds"],
        help="closed-loop rounds of rljc-forest-refined: of each run's N interactions, "
        "N / (ROUNDS + 1) are random and each round collects as many with the forest's "
        "epsilon-greedy policy, then fits it again on all of them",
    )
    p.add_argument(
        "--round-epsilon",
        type=usage.number(0.0, 1.0, high_open=False),
        default=DEFAULTS["round_epsilon"],
        help="epsilon of rljc-forest-refined's rounds: a uniform random action with this "
        "probability",
    )
    p.add_argument(
        "--et-trees",
        type=usage.integer(1),
        default=DEFAULTS["et_trees"],
        help="trees of fqi-extra-trees",
    )
    p.add_argument(
        "--et-iterations",
        type=usage.integer(1),
        default=DEFAULTS["et_iterations"],
        help="FQI iterations of fqi-extra-trees",
    )
    p.add_argument(
        "--neural-iterations",
        type=usage.integer(1),
        default=DEFAULTS["neural_iterations"],
        help="FQI iterations of nfq and nfqca",
    )
    usage.add_out_arguments(
        p,
        "out/gym",
        resume="skip the runs already in OUT/results.json (made with the same settings)",
    )
    return p


def main(argv=None) -> int:
    """``rljc gym --env ID [options]``; returns the exit status (2: a refused command line)."""
    return usage.command(PROG, _main, argv)


def _main(argv) -> int:
    args = parser().parse_args(argv)
    usage.check_resume_overwrite(args)
    names = (
        "episodes",
        "eval_seed",
        "horizon",
        "episode_steps",
        "starts",
        "percepts",
        "frames",
        "frame_size",
        "frame_history",
        "frame_cells",
        "gamma",
        "forest_trees",
        "forest_iterations",
        "forest_alpha",
        "forest_min_leaf",
        "rounds",
        "round_epsilon",
        "et_trees",
        "et_iterations",
        "neural_iterations",
    )
    settings = {k: getattr(args, k) for k in names}
    run(
        args.env,
        args.learners,
        args.sizes,
        args.seeds,
        args.out,
        args.resume,
        args.overwrite,
        settings,
        compile_cache=True,
    )
    print(f"wrote {args.out}/results.json and {args.out}/return.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
