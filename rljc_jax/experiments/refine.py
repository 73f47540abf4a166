"""The improved learner of ``rljc train``: the RLJC forest, its closed-loop
refinement rounds, and FQI+Extra-Trees beside it.

Refinement (``--rounds R --round-size m``): after the forest is fitted on the random
interactions, each round collects ``m`` interactions with an epsilon-greedy version of the
current forest's closed-loop policy (``collect_policy``: walkers from uniform free starts, one
jit), adds them to the database and fits the forest again on all of it, then scores it. Every
round is checkpointed (``forest_checkpoint.npz``, the added positions in
``rounds_data.npz``, ``rounds.json``), so ``--resume`` continues after the last complete round
to the same result (collection and fit are deterministic under the seed), and a resumed run
may ask for more rounds than the first. For tests, ``RLJC_TRAIN_INTERRUPT_AFTER_ROUND=k``
raises ``KeyboardInterrupt`` right after round ``k``'s checkpoint (a simulated Ctrl-C).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import cast

import jax
import numpy as np

import rljc_jax as rj
from rljc_jax.envs import collect_policy
from rljc_jax.forest_fit import progress_line
from rljc_jax.io import write_json, write_npz

__all__ = [
    "learner_entry",
    "forest_config",
    "final_round",
    "check_resume_rounds",
    "fit_forest",
    "forest_stage",
    "concat_transitions",
    "round_key",
    "fit_extra_trees",
]

FOREST_CHECKPOINT = "forest_checkpoint.npz"
ROUNDS_DATA = "rounds_data.npz"
ROUNDS_STATE = "rounds.json"
INTERRUPT_ENV = "RLJC_TRAIN_INTERRUPT_AFTER_ROUND"
MOVES = ("pos", "action", "reward", "next_pos", "done")  # the added interactions, as saved
_ROUND_STREAM = 0x726F756E  # "roun": keeps round keys apart from collection and evaluation


def learner_entry(name: str, interactions: int, scores: dict, seconds: float, model) -> dict:
    """One entry of ``metrics.json``'s ``learners`` list."""
    entry = {"name": name, "interactions": int(interactions)}
    keys = ("normalized_score", "success_rate", "mean_return", "value_correlation",
            "policy_agreement")  # fmt: skip
    entry.update({k: scores.get(k) for k in keys})
    entry["seconds"] = round(float(seconds), 3)
    entry["leaves"] = int(model.n_leaves)
    entry["bytes"] = int(model.nbytes)
    return entry


def forest_config(cfg) -> rj.RLJCConfig:
    """The forest's gate (``FOREST_CONFIG``, or ``BAGGED_CONFIG`` for the fixed-point trees,
    at the run's ``forest_alpha`` and ``forest_min_leaf`` if set) with the run's seed and
    discount."""
    base = rj.BAGGED_CONFIG if cfg.forest_growth == "fixed-point" else rj.FOREST_CONFIG
    leaf = {} if cfg.forest_min_leaf is None else {"min_leaf_size": cfg.forest_min_leaf}
    return base.replace(seed=cfg.seed, gamma=cfg.gamma, alpha=cfg.forest_alpha, **leaf)


def final_round(cfg):
    """The run's settings for its last round's forest: ``final_trees`` trees where set."""
    return cfg if cfg.final_trees is None else cfg.replace(forest_trees=cfg.final_trees)


def fit_forest(cfg, data: rj.Transitions, label: str = "forest", warm_start=None):
    """``rj.fit_forest`` (or, ``forest_growth == "fixed-point"``, ``rj.fit_bagged``) with the
    run's settings; one progress line per FQI iteration (per tree). ``warm_start``: the last
    round's forest, which starts the FQI of ``round_iterations`` iterations (given only when
    that is set)."""
    if cfg.forest_growth == "fixed-point":

        def tree_done(s):
            print(f"{label}: tree {s.iteration + 1:3d}/{cfg.forest_trees}: "
                  f"{int(s.mean_leaves):6d} leaves, {s.rounds:4d} outer iterations, "
                  f"{s.seconds:7.2f} s", flush=True)  # fmt: skip

        return rj.fit_bagged(
            data, forest_config(cfg), cfg.forest_trees, bootstrap=cfg.forest_bootstrap,
            action_low=[0.0], action_high=[360.0], callback=tree_done, workers=cfg.forest_workers,
            self_loops=cfg.forest_self_loops,
        )  # fmt: skip

    def progress(s):
        print(f"{label}: {progress_line(s)}", flush=True)

    iterations = cfg.forest_iterations if warm_start is None else cfg.round_iterations
    return rj.fit_forest(
        data, forest_config(cfg), cfg.forest_trees, iterations=iterations, warm_start=warm_start,
        regrow_every=cfg.forest_regrow_every, bootstrap=cfg.forest_bootstrap,
        cuts=cfg.forest_cuts, self_loops=cfg.forest_self_loops,
        action_low=[0.0], action_high=[360.0], callback=progress,
    )  # fmt: skip


def concat_transitions(a: rj.Transitions, b: rj.Transitions) -> rj.Transitions:
    """``a`` then ``b`` (host arrays; the sensor's rows have one width)."""

    def cat(x, y):
        return None if x is None else np.concatenate([np.asarray(x), np.asarray(y)])

    def percepts(p, q):
        return rj.Percepts(bits=cat(p.bits, q.bits), real=cat(p.real, q.real))

    return rj.Transitions(
        obs=percepts(a.obs, b.obs), action=cat(a.action, b.action),
        reward=cat(a.reward, b.reward), next_obs=percepts(a.next_obs, b.next_obs),
        done=cat(a.done, b.done),
    )  # fmt: skip


def round_key(seed: int, r: int):
    """The collection key of refinement round ``r`` (1-based)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), _ROUND_STREAM), r)


def _load_rounds(folder: Path):
    """``(forest, added moves dict, state)`` of a checkpointed forest stage, or None."""
    state_path, ckpt = folder / ROUNDS_STATE, folder / FOREST_CHECKPOINT
    added = folder / ROUNDS_DATA
    if not (state_path.exists() and ckpt.exists()):
        if state_path.exists() or ckpt.exists():
            found, missing = (ckpt, state_path) if ckpt.exists() else (state_path, ckpt)
            print(f"--resume: {folder} holds {found.name} but not {missing.name}; fitting the "
                  "forest again", flush=True)  # fmt: skip
        return None
    state = json.loads(state_path.read_text())
    forest = rj.load(ckpt)
    if not isinstance(forest, rj.RLJCForest):
        raise ValueError(f"--resume: {ckpt} is not a forest checkpoint")
    moves = {}
    if state["rounds"]:
        try:
            with np.load(added) as z:
                moves = {k: z[k] for k in MOVES}
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"--resume: cannot read {added}: {e}") from None
        if moves["reward"].shape[0] != state["rounds"][-1]["interactions"] - state["initial"]:
            raise ValueError(f"--resume: {added} does not match {state_path}")
    return forest, moves, state


def check_resume_rounds(cfg, folder: Path) -> None:
    """Refuse, before any work, to collect more rounds with a run's final forest (one of
    ``--final-trees`` trees, where they differ from ``--forest-trees``)."""
    state_path, ckpt = folder / ROUNDS_STATE, folder / FOREST_CHECKPOINT
    if not (cfg.forest and state_path.exists() and ckpt.exists()):
        return
    done = len(json.loads(state_path.read_text())["rounds"])
    if (
        done < cfg.rounds
        and done
        and cast(rj.RLJCForest, rj.load(ckpt)).n_trees != cfg.forest_trees
    ):
        raise ValueError("--resume: the checkpoint's forest is its run's final one "
                         "(--final-trees); it collects no more rounds (start again in another "
                         "--out)")  # fmt: skip


def _checkpoint(folder: Path, cfg, forest, moves, state) -> None:
    forest.save(folder / FOREST_CHECKPOINT)
    if moves["reward"]:
        write_npz(folder / ROUNDS_DATA, **{k: np.concatenate(v) for k, v in moves.items()})
    write_json(folder / ROUNDS_STATE, {**state, "config": cfg.result_fields()})


def forest_stage(cfg, params, sense, data, folder: Path, scorer, sensed, policy_of):
    """The forest on the random data, then the refinement rounds (module docstring).

    ``scorer(model) -> scores dict``; ``sensed(pos, action, reward, next_pos, done) ->
    Transitions``; ``policy_of(model)`` the jitted closed-loop ``positions -> headings``.
    Returns ``(learners, forest, rounds)``: the ``rljc-forest`` entry (and
    ``rljc-forest-refined`` after rounds), the last forest, one dict per round.
    """
    moves: dict[str, list] = {k: [] for k in MOVES}
    resumed = _load_rounds(folder) if cfg.resume else None
    if resumed is None:
        t0 = time.perf_counter()
        forest = fit_forest(cfg, data)
        seconds = time.perf_counter() - t0
        state = {"initial": data.n, "forest": learner_entry("rljc-forest", data.n,
                 scorer(forest), seconds, forest), "rounds": []}  # fmt: skip
        _checkpoint(folder, cfg, forest, moves, state)
    else:
        forest, saved, state = resumed
        if len(state["rounds"]) > cfg.rounds:
            raise ValueError(f"--resume: the checkpoint holds {len(state['rounds'])} rounds, "
                             f"more than --rounds {cfg.rounds}")  # fmt: skip
        if saved:
            for k in MOVES:
                moves[k].append(saved[k])
            data = concat_transitions(data, sensed(*(saved[k] for k in MOVES)))
        print(f"resuming the forest after round {len(state['rounds'])} "
              f"({data.n} interactions)", flush=True)  # fmt: skip
    rounds = state["rounds"]
    for r in range(len(rounds) + 1, cfg.rounds + 1):
        t0 = time.perf_counter()
        t = collect_policy(round_key(cfg.seed, r), params, policy_of(forest), cfg.round_size,
                           cfg.round_epsilon)  # fmt: skip
        new = [np.asarray(x) for x in t]
        for k, v in zip(MOVES, new, strict=True):
            moves[k].append(v)
        data = concat_transitions(data, sensed(*new))
        t1 = time.perf_counter()
        warm = forest if cfg.round_iterations is not None else None
        forest = fit_forest(final_round(cfg) if r == cfg.rounds else cfg, data,
                            label=f"round {r}", warm_start=warm)  # fmt: skip
        fit_seconds = time.perf_counter() - t1
        scores = scorer(forest)
        entry = {"round": r, "interactions": data.n, "exits_collected": int(new[4].sum()),
                 **scores, "leaves": forest.n_leaves, "fit_seconds": round(fit_seconds, 3),
                 "seconds": round(time.perf_counter() - t0, 3)}  # fmt: skip
        rounds.append(entry)
        print(f"round {r}: {data.n} interactions ({entry['exits_collected']} exits collected), "
              f"score {scores['normalized_score']:.3f}, success {scores['success_rate']:.3f}, "
              f"{forest.n_leaves} leaves ({entry['seconds']:.1f} s)", flush=True)  # fmt: skip
        _checkpoint(folder, cfg, forest, moves, state)
        stop = os.environ.get(INTERRUPT_ENV)
        if stop and r >= int(stop):  # a simulated Ctrl-C right after the round's checkpoint
            raise KeyboardInterrupt
    learners = [state["forest"]]
    if rounds:
        last = rounds[-1]
        seconds = state["forest"]["seconds"] + sum(x["fit_seconds"] for x in rounds)
        learners.append(learner_entry("rljc-forest-refined", last["interactions"], last, seconds,
                                      forest))  # fmt: skip
    return learners, forest, rounds


def fit_extra_trees(cfg, data: rj.Transitions):
    """FQI+Extra-Trees (``rljc_jax.baselines``) on the run's data, one line per iteration."""
    from rljc_jax.baselines import fit_extra_trees as fit

    return fit(
        data, gamma=cfg.gamma, iterations=cfg.extra_trees_iterations,
        n_trees=cfg.extra_trees_trees, action_low=[0.0], action_high=[360.0], seed=cfg.seed,
        callback=lambda s: print(f"extra-trees: iter {s['iteration']:3d} "
                                 f"({s['seconds']:.2f} s)", flush=True),
    )  # fmt: skip
