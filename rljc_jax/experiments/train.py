"""``rljc train``: the paper's visual navigation experiment (section 4), end to end, with RLVC.

Pipeline (each stage timed, seconds in ``metrics.json``):

1. **tapestry_sift**: the procedural COIL-like tapestry, SIFT on it, the visual vocabulary
   (Eq. 11) and the jitted sensor (position -> window -> visual-word ids).
2. **collection**: ``n_interactions`` transitions of the fully random exploration policy
   (``collect_random``: uniform free positions, uniform headings in [0, 360) degrees), sensed at
   ``pos`` and ``next_pos``; and, for RLVC, a *separate* random dataset of the same size whose
   headings are drawn uniformly from the 4 discrete actions (no quantization of continuous moves).
3. **learning**: ``rljc_jax.fit`` with ``action_low=[0], action_high=[360]``; one progress line
   per outer iteration; the model and a small JSON run state are checkpointed after every
   iteration (``checkpoint.npz``, ``state.json``), so ``--resume`` continues an interrupted run
   to the same result (the data is recomputed: collection is deterministic under the seed).
4. **ground_truth** (in a thread beside stages 1 and 2; ``ground_truth_wait``: what stage 2's end
   waited for it): the fine continuous reference, its value map and the random and reference
   policies' episodes, which every score below is measured against.
5. **evaluation**: the closed-loop policy ``sense`` composed with ``model.policy_fn()`` (heading =
   ``action[:, 0]``) inside ``jit``, scored by ``rljc_jax.envs.maze.evaluate.evaluate`` against
   the uniform random policy and the fine continuous reference; ``value_correlation`` = Pearson
   correlation of RLJC's V (Eq. 15, on the sensor's percepts at a grid of cell centres, exit
   cells excluded) with the fine reference's V at the same positions.
6. **rlvc**: ``fit_rlvc`` on the 4-action dataset (action ``i`` = heading ``90 i``: right, up,
   left, down), scored the same way.

Outputs in ``--out``: ``metrics.json``, ``policy.png``, ``values.png``, ``growth.png``,
``tapestry.png``, ``model.npz``, ``rlvc_model.npz``, ``checkpoint.npz``, ``state.json`` (and the
forest's, :data:`RUN_FILES`). The settings and ``--out`` are checked before anything is written:
a fresh run into a folder that holds another run is refused unless ``--overwrite``.

Ctrl-C during learning leaves a usable checkpoint and exits with status 130. For tests, the
environment variable ``RLJC_TRAIN_INTERRUPT_AFTER=k`` raises ``KeyboardInterrupt`` right after
the checkpoint of outer iteration ``k`` is written (a simulated Ctrl-C).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, cast

import cv2
import jax
import jax.numpy as jnp
import numpy as np

import rljc_jax as rj
from rljc_jax.cache import enable_compilation_cache
from rljc_jax.envs import (
    collect_discrete,
    collect_random,
    get_maze,
)
from rljc_jax.envs.maze.evaluate import (
    baselines,
    evaluate,
    policy_agreement,
    policy_points,
)
from rljc_jax.envs.maze.ground_truth import (
    GRID_HEADINGS,
    fine_reference,
    grid_centres,
    grid_value_iteration,
)
from rljc_jax.experiments import figures, usage
from rljc_jax.experiments import refine as refinement
from rljc_jax.experiments.config import (
    TrainConfig,
    build_parser,
    config_from_args,
    retired_changes,
)
from rljc_jax.io import write_json
from rljc_jax.vision import build_vocabulary, make_sensor, make_tapestry

__all__ = [
    "main",
    "run",
    "TrainConfig",
    "sensed_transitions",
    "real_transitions",
    "closed_loop",
    "rljc_heading",
    "rlvc_heading",
    "value_grid",
    "learnt_values",
    "score",
    "score_model",
    "build_sensor",
    "data_keys",
]

INTERRUPT_ENV = "RLJC_TRAIN_INTERRUPT_AFTER"
CHECKPOINT = "checkpoint.npz"
STATE = "state.json"
RUN_FILES = ("metrics.json", "policy.png", "values.png", "growth.png", "tapestry.png",
             "model.npz", "rlvc_model.npz", "forest_model.npz", CHECKPOINT, STATE,
             refinement.FOREST_CHECKPOINT, refinement.ROUNDS_DATA,
             refinement.ROUNDS_STATE)  # fmt: skip
"""The files of a run in its output folder (finished or interrupted)."""
PAPER = {
    "interactions": 10000,
    "iterations": 183,
    "joint_classes": 896,
    "visual_tests": 586,
    "action_tests": 309,
    "seconds": 6 * 3600,
    "rlvc_classes": 205,
    "rlvc_values": 820,
    "vocabulary_keypoints": 5520,
    "vocabulary_features": 2467,
}
"""Numbers the paper reports (section 4), for comparison only."""
PROG = "rljc train"
TARGETS = {"normalized_score": 0.9, "success_rate": 0.95, "value_correlation": 0.9}


# ------------------------------------------------------------------------------ small helpers
class Timer:
    """Accumulates wall seconds per named stage."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, stage: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t


def _finite(x):
    """``float(x)``, or None for NaN/inf (JSON has no NaN)."""
    x = float(x)
    return x if math.isfinite(x) else None


@contextlib.contextmanager
def _sigint_deferred():
    """Hold Ctrl-C while a checkpoint is written; raise it once the write is complete."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda *_: caught.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


# ------------------------------------------------------------------------------------- stages
def build_sensor(cfg: TrainConfig):
    """Tapestry, SIFT vocabulary and the jitted sensor (compiled here, not in the collection)."""
    tapestry = make_tapestry(cfg.tapestry_seed)
    vocab = build_vocabulary(tapestry, cfg.epsilon)
    sense = make_sensor(vocab, cfg.window)
    jax.block_until_ready(sense(jnp.full((1, 2), 0.5, jnp.float32)))
    return tapestry, vocab, sense


def sensed_transitions(sense, pos, action, reward, next_pos, done) -> rj.Transitions:
    """Sense both ends of every interaction (host arrays)."""
    return rj.Transitions(
        obs=rj.Percepts(bits=np.asarray(sense(pos).bits)),
        action=np.asarray(action),
        reward=np.asarray(reward, np.float32),
        next_obs=rj.Percepts(bits=np.asarray(sense(next_pos).bits)),
        done=np.asarray(done, bool),
    )


def real_transitions(pos, action, reward, next_pos, done) -> rj.Transitions:
    """The interactions with the state itself as real percept components (host arrays): the
    position oracle of the maze, the point of the hypercube."""
    return rj.Transitions(
        obs=rj.Percepts(real=np.asarray(pos)), action=np.asarray(action),
        reward=np.asarray(reward, np.float32), next_obs=rj.Percepts(real=np.asarray(next_pos)),
        done=np.asarray(done, bool),
    )  # fmt: skip


def data_keys(seed: int):
    """``(rljc_key, rlvc_key)``: the collection keys of the two datasets of a run."""
    return jax.random.split(jax.random.PRNGKey(seed))


def collect(cfg: TrainConfig, params, sense):
    """The RLJC dataset (continuous headings) and the RLVC dataset (4 discrete actions)."""
    k_rljc, k_rlvc = data_keys(cfg.seed)
    rt = collect_random(k_rljc, params, cfg.n_interactions)
    data = sensed_transitions(sense, rt.pos, rt.action, rt.reward, rt.next_pos, rt.done)
    discrete = sensed_transitions(
        sense, *collect_discrete(k_rlvc, params, cfg.n_interactions, GRID_HEADINGS)
    )
    return data, discrete


def _progress_line(s: rj.IterationStats) -> str:
    return (
        f"iter {s.iteration:4d} | joint classes {s.n_leaves:5d} | aliased {s.n_aliased:5d} | "
        f"splits visual {s.splits_percept:4d} action {s.splits_action:4d} | "
        f"FQI {s.fqi_iterations:4d} | {s.seconds:6.2f} s"
    )


class Checkpointer:
    """``fit`` callback: print the progress line, save ``checkpoint.npz`` and ``state.json``."""

    def __init__(self, folder: Path, cfg: TrainConfig, prior_seconds: float = 0.0):
        self.folder, self.cfg, self.prior = folder, cfg, prior_seconds
        self.start = time.perf_counter()
        stop = os.environ.get(INTERRUPT_ENV)
        self.interrupt_after = int(stop) if stop else None

    def learning_seconds(self) -> float:
        return self.prior + time.perf_counter() - self.start

    def __call__(self, model) -> None:
        last = model.history[-1]
        print(_progress_line(last), flush=True)
        with _sigint_deferred():
            model.save(self.folder / CHECKPOINT)
            state = {
                "config": self.cfg.result_fields(),
                "iteration": last.iteration,
                "n_leaves": model.n_leaves,
                "complete": model.complete,
                "learning_seconds": self.learning_seconds(),
            }
            write_json(self.folder / STATE, state)
        if self.interrupt_after is not None and last.iteration >= self.interrupt_after:
            raise KeyboardInterrupt


def _read_state(path: Path) -> dict:
    try:
        state = json.loads(path.read_text())
        state["config"].items()
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise usage.UsageError(f"--resume: {path} is not a run state ({e})") from None
    return state


def settings_diff(saved: dict, now: dict, default: dict) -> str:
    """The settings that differ between a saved run and this one, by flag: ``--alpha 0.05 /
    0.01`` (saved, now; a key the saved run lacks had its value in ``default``)."""
    diff = [f"--{k.replace('_', '-')} {saved.get(k, default.get(k))!r} / {v!r}"
            for k, v in now.items() if saved.get(k, default.get(k)) != v]  # fmt: skip
    diff += [f"--{k.replace('_', '-')} {v!r} / (no longer an option)"
             for k, v in retired_changes(saved).items()]  # fmt: skip
    return ", ".join(diff)


def check_resume_settings(cfg: TrainConfig, folder: Path) -> None:
    """Refuse (:class:`~rljc_jax.experiments.usage.UsageError`) to resume the run state in
    ``folder`` with other settings than it was made with."""
    state_path = folder / STATE
    if not state_path.exists():
        return
    saved = _read_state(state_path)["config"]
    # a key an older checkpoint lacks had its default
    diff = settings_diff(saved, cfg.result_fields(), TrainConfig().result_fields())
    if diff:
        raise usage.UsageError(f"--resume: the checkpoint in {folder} was made with other "
                               f"settings (checkpoint / now): {diff}")  # fmt: skip


def check_resume(cfg: TrainConfig, folder: Path) -> None:
    """Everything ``--resume`` needs of ``folder``, checked before any work: the run state
    beside its checkpoint, the same settings, rounds the checkpoint's forest can collect."""
    ckpt, state_path = folder / CHECKPOINT, folder / STATE
    if ckpt.exists() and not state_path.exists():
        raise usage.UsageError(f"--resume: {folder} holds {CHECKPOINT} but not {STATE}, so the "
                               "run's settings cannot be checked; start again with "
                               "--overwrite instead of --resume")  # fmt: skip
    check_resume_settings(cfg, folder)
    refinement.check_resume_rounds(cfg, folder)


def _load_resume(cfg: TrainConfig, folder: Path):
    """``(model or None, prior learning seconds)`` from the output folder's checkpoint."""
    ckpt, state_path = folder / CHECKPOINT, folder / STATE
    if not ckpt.exists():
        found = f"{STATE} but no {CHECKPOINT}" if state_path.exists() else f"no {CHECKPOINT}"
        print(f"--resume: {folder} holds {found}; learning from scratch", flush=True)
        return None, 0.0
    state = _read_state(state_path)  # check_run has compared its settings
    model = cast(rj.RLJCModel, rj.load(ckpt))
    print(
        f"resuming from {ckpt}: iteration {model.history[-1].iteration}, "
        f"{model.n_leaves} joint classes{' (complete)' if model.complete else ''}",
        flush=True,
    )
    return model, float(state.get("learning_seconds", 0.0))


def learn(cfg: TrainConfig, data: rj.Transitions, folder: Path):
    """RLJC on continuous headings in degrees, checkpointed; ``(model, learning seconds)``."""
    resume, prior = _load_resume(cfg, folder) if cfg.resume else (None, 0.0)
    if resume is not None and resume.complete:
        return resume, prior
    checkpointer = Checkpointer(folder, cfg, prior)
    model = rj.fit(
        data,
        cfg.rljc_config(),
        action_low=[0.0],
        action_high=[360.0],
        callback=checkpointer,
        resume=resume,
    )
    return model, checkpointer.learning_seconds()


# --------------------------------------------------------------------------------- evaluation
def closed_loop(policy_fn, sense, to_heading):
    """``positions f32[m,2] -> headings f32[m]``: sensor, then the learnt policy, in one jit
    (the percepts as word bitmaps, ``sense.words``: what the models' walks read)."""

    @jax.jit
    def policy(positions):
        return to_heading(policy_fn(sense.words(positions), None))

    return policy


def rljc_heading(action):
    return action[:, 0]


def rlvc_heading(action_id):
    return jnp.asarray(GRID_HEADINGS, jnp.float32)[action_id]


def value_grid(cfg: TrainConfig, params):
    """Cell centres ``f32[g*g, 2]`` and the exit mask ``bool[g, g]`` of the value grid."""
    g = cfg.value_grid
    positions = grid_centres(g).reshape(-1, 2)
    # the figures' call (same static arguments: one compilation)
    return positions, np.asarray(grid_value_iteration(params, g, gamma=cfg.gamma).is_exit)


def reference_values(cfg: TrainConfig, params):
    """``(positions, is_exit, ref, reference_map)``: the value grid (:func:`value_grid`), the
    fine reference and its ``f32[g, g]`` V there, against which a learnt map is correlated."""
    positions, is_exit = value_grid(cfg, params)
    ref = fine_reference(params, grid=cfg.reference_grid, gamma=cfg.gamma)
    return positions, is_exit, ref, np.asarray(ref.value_at(positions)).reshape(is_exit.shape)


def scoring_ground(cfg: TrainConfig, params):
    """``(reference_values(cfg, params), seconds)``, with the random and reference episodes of
    the evaluation computed too (``evaluate.baselines``, cached for every later score)."""
    t = time.perf_counter()
    values = reference_values(cfg, params)
    baselines(params, cfg.n_eval_starts, cfg.horizon, cfg.seed, cfg.gamma, cfg.reference)
    return values, time.perf_counter() - t


def learnt_values(value_fn, sense, positions, g: int) -> np.ndarray:
    """``f32[g, g]`` V of the learnt model at the grid positions, seen through the sensor."""
    return np.asarray(jax.jit(value_fn)(sense.words(positions), None)).reshape(g, g)


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation (NaN if one side is constant)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.std() == 0 or b.std() == 0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def score(cfg: TrainConfig, params, policy, value_map, reference_map, is_exit) -> tuple[dict, Any]:
    """Closed-loop numbers and value correlation of one learnt model, and the evaluation's
    result."""
    result = evaluate(
        policy,
        params,
        n_starts=cfg.n_eval_starts,
        horizon=cfg.horizon,
        seed=cfg.seed,
        gamma=cfg.gamma,
        reference=cfg.reference,
    )
    keep = ~is_exit
    return {
        "normalized_score": _finite(result.score),
        "success_rate": _finite(result.success_rate),
        "mean_return": _finite(result.J),
        "steps_to_exit": _finite(result.mean_steps),
        "value_correlation": _finite(pearson(value_map[keep], reference_map[keep])),
        "policy_agreement": policy_agreement(
            policy, params, gamma=cfg.gamma, reference=cfg.reference
        ),
    }, result


def score_model(cfg: TrainConfig, params, sense, model, positions, reference_map, is_exit):
    """:func:`score` of a model of continuous headings seen through the sensor."""
    value_map = learnt_values(model.value_fn(), sense, positions, cfg.value_grid)
    policy = closed_loop(model.policy_fn(), sense, rljc_heading)
    return score(cfg, params, policy, value_map, reference_map, is_exit)[0]


def _episode_dict(stats) -> dict:
    return {
        "mean_return": _finite(stats.J),
        "success_rate": _finite(stats.success_rate),
        "steps_to_exit": _finite(stats.mean_steps),
    }


# ------------------------------------------------------------------------------------- run
def versions() -> dict:
    return {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "rljc_jax": rj.__version__,
        "backend": jax.default_backend(),
    }


def _model_summary(model) -> dict:
    return {
        "iterations": int(model.history[-1].iteration),
        "joint_classes": int(model.n_leaves),
        "visual_tests": int(model.n_percept_tests),
        "action_tests": int(model.n_action_tests),
    }


def run(cfg: TrainConfig) -> dict:
    """Run the experiment; write every output into ``cfg.out``; return the metrics.

    Refuses (:class:`~rljc_jax.experiments.usage.UsageError`, before writing anything) an
    ``--out`` it cannot write, a fresh run into a folder that holds another run (unless
    ``cfg.overwrite``) and a ``--resume`` the folder cannot serve."""
    t_total = time.perf_counter()
    check_run(cfg)
    folder = usage.make_out(cfg.out, RUN_FILES, cfg.overwrite)
    if cfg.compile_cache:
        enable_compilation_cache()
    timer = Timer()
    params = get_maze(cfg.maze)
    print(f"rljc train: {cfg.n_interactions} interactions, maze {cfg.maze!r}, seed {cfg.seed}, "
          f"out {folder}", flush=True)  # fmt: skip

    # the scores' ground truth depends on the maze only: it is computed beside the sensor and
    # the collection, in a thread of its own, and waited for before any learning is timed
    with ThreadPoolExecutor(max_workers=1) as pool:
        ground = pool.submit(scoring_ground, cfg, params)
        with timer("tapestry_sift"):
            tapestry, vocab, sense = build_sensor(cfg)
        print(f"vocabulary: {vocab.n_keypoints} interest points, {vocab.size} distinct visual "
              f"features; sensor K = {sense.k_max}  ({timer.seconds['tapestry_sift']:.2f} s)",
              flush=True)  # fmt: skip
        with timer("collection"):
            data, discrete = collect(cfg, params, sense)
        print(f"collected 2 x {data.n} interactions, {int(data.done.sum())} exits "
              f"({timer.seconds['collection']:.2f} s)", flush=True)  # fmt: skip
        with timer("ground_truth_wait"):
            truth, timer.seconds["ground_truth"] = ground.result()
    positions, is_exit, ref, reference_map = truth

    model, learning_seconds = learn(cfg, data, folder)
    timer.seconds["learning"] = learning_seconds
    model.save(folder / "model.npz")
    summary = _model_summary(model)
    print(f"RLJC: k = {summary['iterations']}, {summary['joint_classes']} joint classes, "
          f"{summary['visual_tests']} visual / {summary['action_tests']} action tests "
          f"({learning_seconds:.2f} s)", flush=True)  # fmt: skip

    with timer("evaluation"):
        rljc_map = learnt_values(model.value_fn(), sense, positions, cfg.value_grid)
        policy = closed_loop(model.policy_fn(), sense, rljc_heading)
        rljc_scores, result = score(cfg, params, policy, rljc_map, reference_map, is_exit)
    print(f"RLJC evaluation: {_fmt(rljc_scores)} ({timer.seconds['evaluation']:.2f} s)",
          flush=True)  # fmt: skip

    rlvc = None
    if cfg.rlvc:
        with timer("rlvc"):
            rlvc_model = rj.fit_rlvc(discrete, len(GRID_HEADINGS), cfg.rljc_config())
            rlvc_model.save(folder / "rlvc_model.npz")
            rlvc_map = learnt_values(rlvc_model.value_fn(), sense, positions, cfg.value_grid)
            rlvc_policy = closed_loop(rlvc_model.policy_fn(), sense, rlvc_heading)
            rlvc_scores, _ = score(cfg, params, rlvc_policy, rlvc_map, reference_map, is_exit)
        rlvc = {
            "interactions": discrete.n,
            "iterations": int(rlvc_model.history[-1].iteration),
            "classes": int(rlvc_model.n_leaves),
            "visual_tests": int(rlvc_model.n_percept_tests),
            "n_values": int(rlvc_model.n_values),
            **rlvc_scores,
            "seconds": timer.seconds["rlvc"],
        }
        print(f"RLVC: {rlvc['classes']} classes x 4 = {rlvc['n_values']} values, "
              f"{_fmt(rlvc_scores)} ({timer.seconds['rlvc']:.2f} s)", flush=True)  # fmt: skip

    learners = [refinement.learner_entry("rljc-paper", data.n, rljc_scores, learning_seconds,
                                          model)]  # fmt: skip
    if rlvc is not None:
        learners.append(refinement.learner_entry("rlvc", discrete.n, rlvc_scores, rlvc["seconds"],
                                                 rlvc_model))  # fmt: skip
    learners_extra, rounds = _improved(cfg, params, sense, data, folder, timer, positions,
                                       reference_map, is_exit)  # fmt: skip
    learners += learners_extra

    with timer("figures"):
        _figures(folder, cfg, params, tapestry, model, policy, ref, positions, is_exit, rljc_map)

    timer.seconds["total"] = time.perf_counter() - t_total
    metrics = {
        "seed": cfg.seed,
        "interactions": data.n,
        **summary,
        "seconds": {k: round(v, 3) for k, v in timer.seconds.items()},
        **rljc_scores,
        "rlvc": rlvc,
        "learners": learners,
        "rounds": rounds,
        "reference": _episode_dict(result.reference),
        "random": _episode_dict(result.random),
        "evaluation": {"n_starts": cfg.n_eval_starts, "horizon": cfg.horizon,
                       "reference_grid": cfg.reference_grid, "value_grid": cfg.value_grid},
        "vocabulary": {"keypoints": int(vocab.n_keypoints), "features": int(vocab.size),
                       "sensor_k": int(sense.k_max)},  # fmt: skip
        "resumed": bool(cfg.resume),
        "targets": TARGETS,
        "paper": PAPER,
        "config": cfg.flat(),
        "versions": versions(),
    }  # fmt: skip
    write_json(folder / "metrics.json", metrics)
    for e in learners:
        print(f"{e['name']:>20}: {e['interactions']:6d} interactions, score "
              f"{_num(e['normalized_score'])}, success {_num(e['success_rate'])}, value corr. "
              f"{_num(e['value_correlation'])}, agreement {_num(e['policy_agreement'])}, "
              f"{e['leaves']} leaves, {e['seconds']:.1f} s", flush=True)  # fmt: skip
    print(f"total {timer.seconds['total']:.2f} s; wrote {folder / 'metrics.json'}", flush=True)
    return metrics


def check_run(cfg: TrainConfig) -> None:
    """The checks of :func:`run` that come before any work: ``--out``, another run there,
    ``--resume``, the optional dependencies."""
    folder = usage.check_out(cfg.out)
    if cfg.resume:
        check_resume(cfg, folder)
    else:
        usage.check_fresh(folder, RUN_FILES, cfg.overwrite, resumable=True)
    if cfg.extra_trees:
        try:
            import sklearn  # noqa: F401
        except ImportError:
            raise usage.UsageError("--extra-trees needs scikit-learn (the baselines extra: "
                                   "pip install -e '.[baselines]')") from None  # fmt: skip


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _improved(cfg, params, sense, data, folder, timer, positions, reference_map, is_exit):
    """The forest (and its refinement rounds) and FQI+Extra-Trees: ``(learners, rounds)``."""
    learners, rounds = [], None

    def scorer(m):
        return score_model(cfg, params, sense, m, positions, reference_map, is_exit)

    if cfg.forest:
        with timer("forest"):
            entries, forest, rounds = refinement.forest_stage(
                cfg, params, sense, data, folder, scorer,
                sensed=lambda *moves: sensed_transitions(sense, *moves),
                policy_of=lambda m: closed_loop(m.policy_fn(), sense, rljc_heading),
            )  # fmt: skip
            forest.save(folder / "forest_model.npz")
        learners += entries
    if cfg.extra_trees:
        with timer("extra_trees"):
            t0 = time.perf_counter()
            model = refinement.fit_extra_trees(cfg, data)
            seconds = time.perf_counter() - t0
            learners.append(refinement.learner_entry("fqi-extra-trees", data.n, scorer(model),
                                                     seconds, model))  # fmt: skip
    return learners, rounds


def _fmt(scores: dict) -> str:
    return ", ".join(f"{k} {v:.3f}" if v is not None else f"{k} n/a" for k, v in scores.items())


def _figures(folder, cfg, params, tapestry, model, policy, ref, positions, is_exit, rljc_map):
    """policy.png, values.png, growth.png and tapestry.png."""
    points = policy_points(params)
    headings = np.asarray(policy(jnp.asarray(points)))
    figures.save_policy(folder / "policy.png", points, headings, params,
                        f"RLJC greedy heading ({model.n_leaves} joint classes)")  # fmt: skip
    grid = np.asarray(grid_value_iteration(params, cfg.value_grid, gamma=cfg.gamma).values)
    masked = np.where(is_exit, np.nan, rljc_map)
    ref_map = np.asarray(ref.value_at(positions)).reshape(is_exit.shape)
    figures.save_values(
        folder / "values.png",
        [
            (f"{cfg.value_grid}x{cfg.value_grid} grid, 4 actions (Fig. 3a)",
             np.where(is_exit, np.nan, grid)),
            ("fine continuous reference", np.where(is_exit, np.nan, ref_map)),
            ("RLJC, from percepts (Fig. 3b)", masked),
        ],
        params,
    )  # fmt: skip
    figures.save_growth(folder / "growth.png", model.history)
    figures.save_tapestry(folder / "tapestry.png", tapestry, params)


# ------------------------------------------------------------------------------------- CLI
def main(argv=None) -> int:
    """``rljc train [options]``; returns the exit status (2: a refused command line, one line
    on stderr naming the flag)."""
    return usage.command(PROG, _main, argv)


def _main(argv) -> int:
    args = build_parser(PROG).parse_args(argv)
    try:
        cfg = config_from_args(args)
    except TypeError as e:
        raise usage.UsageError(str(e)) from None
    try:
        run(cfg)
    except KeyboardInterrupt:
        ckpt = Path(cfg.out) / CHECKPOINT
        where = f"checkpoint {ckpt}" if ckpt.exists() else "no checkpoint yet"
        print(f"\ninterrupted; {where}. Continue with: rljc train --resume --out {cfg.out} "
              "(and the same options)", file=sys.stderr, flush=True)  # fmt: skip
        return 130
    return 0
