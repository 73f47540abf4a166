"""``rljc scaling-actions --family chain``: how does RLJC scale with the dimensionality of the
action? (the paper's open question), on the smallest task.

A family of chain tasks indexed by the number of action components ``a``. The chain has
``n_states`` states ``0 .. n_states - 1``, each seen as one visual word (its id); the last state
is the goal (entering it gives reward 1 and ends the episode). The action is ``[0, 1]^a``:

- component 0 is the move: ``a_0 < 0.5`` steps left, ``a_0 >= 0.5`` steps right;
- for ``a >= 2``, component 1 is a "gear": a right step only succeeds when ``a_1 < 0.3``
  (otherwise the agent stays put);
- components ``2 .. a - 1`` are distractors that change nothing.

So an optimal action satisfies ``a_0 >= 0.5`` (and ``a_1 < 0.3`` when ``a >= 2``), and
``V*(s) = gamma ** (goal - 1 - s)``. Every task gets the same number of random interactions; we
record joint classes, action tests (relevant and distractor), fit seconds, the fraction of states
whose greedy action is optimal and the largest value error.

Usage::

    rljc scaling-actions --family chain --dims 1 2 3 4 --n 4000 --out out/scaling
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

import rljc_jax as rj
from rljc_jax.experiments import usage
from rljc_jax.io import write_json
from rljc_jax.tree import ACTION

__all__ = ["make_chain_task", "optimal_action_mask", "run_one", "run", "plot", "main",
           "run_command"]  # fmt: skip

PROG = "rljc scaling-actions --family chain"
DESCRIPTION = (
    "Measure how RLJC scales with the dimensionality of the action on a chain of states seen "
    "as one visual word each: component 0 of the action moves left or right, component 1 is "
    "a gear that a right step needs below 0.3, the others change nothing. Every task gets the "
    "same number of random interactions; OUT/results.json records joint classes, action tests, "
    "fit seconds and the fraction of optimal greedy actions, and OUT/scaling.png plots them."
)
RUN_FILES = ("results.json", "scaling.png")
"""The files of a run in its output folder."""

GEAR = 0.3  # a right step succeeds only when a_1 < GEAR (a >= 2)


def make_chain_task(n_dims: int, n: int, n_states: int = 6, seed: int = 0) -> rj.Transitions:
    """``n`` random interactions of the chain with ``n_dims`` action components."""
    if n_dims < 1:
        raise ValueError(f"n_dims must be >= 1, got {n_dims}")
    if n_states < 2:
        raise ValueError(f"n_states must be >= 2, got {n_states}")
    rng = np.random.default_rng(seed)
    goal = n_states - 1
    s = rng.integers(0, goal, n)  # the goal is terminal: never a start state
    action = rng.uniform(0.0, 1.0, (n, n_dims)).astype(np.float32)
    right = action[:, 0] >= 0.5
    if n_dims >= 2:
        move = np.where(right, np.where(action[:, 1] < GEAR, 1, 0), -1)
    else:
        move = np.where(right, 1, -1)
    s2 = np.clip(s + move, 0, goal)
    done = s2 == goal
    reward = done.astype(np.float32)
    obs = rj.Percepts(bits=s[:, None].astype(np.int32))
    nxt = rj.Percepts(bits=s2[:, None].astype(np.int32))
    return rj.Transitions(obs, action, reward, nxt, done)


def optimal_action_mask(actions: np.ndarray) -> np.ndarray:
    """``bool[m]``: which actions ``float[m, a]`` are optimal in every non-goal state."""
    actions = np.asarray(actions)
    ok = actions[:, 0] >= 0.5
    if actions.shape[1] >= 2:
        ok &= actions[:, 1] < GEAR
    return ok


@dataclass
class Result:
    n_dims: int
    n: int
    n_states: int
    n_leaves: int
    n_percept_tests: int
    n_action_tests: int
    action_tests_per_component: list
    distractor_action_tests: int
    iterations: int
    fit_seconds: float  # the timed fit (after a warm-up fit when ``warm``: no compilation)
    first_fit_seconds: float  # the first fit, JIT compilation included
    fraction_optimal: float
    max_value_error: float


def run_one(n_dims: int, n: int, n_states: int = 6, seed: int = 0, config=None,
            warm: bool = True) -> Result:  # fmt: skip
    """Fit one task of the family and score the greedy policy.

    With ``warm``, the task is fitted twice and the second fit is timed, so that ``fit_seconds``
    measures the algorithm rather than JIT compilation (the fit is deterministic).
    """
    config = rj.RLJCConfig(gamma=0.9, seed=seed) if config is None else config
    data = make_chain_task(n_dims, n, n_states, seed)
    low, high = [0.0] * n_dims, [1.0] * n_dims
    t = time.perf_counter()
    model = rj.fit(data, config, action_low=low, action_high=high)
    first = seconds = time.perf_counter() - t
    if warm:
        t = time.perf_counter()
        model = rj.fit(data, config, action_low=low, action_high=high)
        seconds = time.perf_counter() - t
    states = np.arange(n_states - 1)
    obs = rj.Percepts(bits=states[:, None].astype(np.int32))
    greedy = model.act(obs)
    v_true = config.gamma ** (n_states - 2 - states)
    tree = model.tree
    kinds, index = tree.kind[: tree.n_nodes], tree.index[: tree.n_nodes]
    per_comp = [int(np.sum((kinds == ACTION) & (index == i))) for i in range(n_dims)]
    return Result(
        n_dims=n_dims,
        n=n,
        n_states=n_states,
        n_leaves=model.n_leaves,
        n_percept_tests=model.n_percept_tests,
        n_action_tests=model.n_action_tests,
        action_tests_per_component=per_comp,
        distractor_action_tests=int(sum(per_comp[2:])),
        iterations=len(model.history),
        fit_seconds=seconds,
        first_fit_seconds=first,
        fraction_optimal=float(np.mean(optimal_action_mask(greedy))),
        max_value_error=float(np.max(np.abs(model.value(obs) - v_true))),
    )


def run(dims=(1, 2, 3, 4), n: int = 4000, n_states: int = 6, seed: int = 0, config=None,
        warm: bool = True, progress: bool = True) -> list[Result]:  # fmt: skip
    """One result per action dimensionality, with the same interaction budget ``n``."""
    results = []
    for d in dims:
        r = run_one(int(d), n, n_states, seed, config, warm)
        results.append(r)
        if progress:
            print(
                f"a={r.n_dims}  leaves {r.n_leaves:4d}  action tests {r.n_action_tests:4d} "
                f"(distractor {r.distractor_action_tests})  iterations {r.iterations:3d}  "
                f"optimal {r.fraction_optimal:.2f}  |dV| {r.max_value_error:.3f}  "
                f"fit {r.fit_seconds:.2f}s (first {r.first_fit_seconds:.2f}s)",
                flush=True,
            )
    return results


def plot(results: list[Result], path=None):
    """Four panels vs ``a``: leaves, action tests, fit seconds, fraction of optimal actions."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    a = [r.n_dims for r in results]
    panels = [
        ("joint classes (leaves)", [r.n_leaves for r in results]),
        ("action tests", [r.n_action_tests for r in results]),
        ("fit seconds (compiled)", [r.fit_seconds for r in results]),
        ("fraction of optimal greedy actions", [r.fraction_optimal for r in results]),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.2))
    for ax, (title, ys) in zip(axes, panels, strict=True):
        ax.plot(a, ys, "o-")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("action components a")
        ax.set_xticks(a)
    axes[1].plot(a, [r.distractor_action_tests for r in results], "s--", label="on distractors")
    axes[1].legend(fontsize=8)
    axes[3].set_ylim(-0.05, 1.05)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


def parser() -> usage.Parser:
    """The options of ``rljc scaling-actions --family chain``."""
    p = usage.Parser(PROG, DESCRIPTION, allow_abbrev=False)
    p.add_argument("--dims", type=usage.integer(1), nargs="+", default=[1, 2, 3, 4],
                   metavar="A", help="action components of the tasks")  # fmt: skip
    p.add_argument("--n", type=usage.integer(1), default=4000,
                   help="random interactions per task")  # fmt: skip
    p.add_argument("--states", type=usage.integer(2), default=6,
                   help="chain length (including the goal)")  # fmt: skip
    p.add_argument("--seed", type=usage.seed, default=0, help="seed of the interactions")
    p.add_argument("--warm", action=argparse.BooleanOptionalAction, default=True,
                   help="time a second fit of each task (excludes JIT compilation)")  # fmt: skip
    usage.add_out_arguments(p, "out/scaling_action_dims", resume=None)
    return p


def run_command(argv) -> int:
    """The body of :func:`main` (``rljc scaling-actions --family chain`` runs it too)."""
    args = parser().parse_args(argv)
    folder = usage.check_out(args.out)
    usage.check_fresh(folder, RUN_FILES, args.overwrite, resumable=False)
    folder = usage.make_out(folder, RUN_FILES, args.overwrite)
    results = run(args.dims, args.n, args.states, args.seed, warm=args.warm)
    write_json(os.path.join(args.out, "results.json"), [asdict(r) for r in results])
    plot(results, os.path.join(args.out, "scaling.png"))
    print(f"wrote {args.out}/results.json and {args.out}/scaling.png", flush=True)
    return 0


def main(argv=None) -> int:
    """``rljc scaling-actions --family chain [options]``; returns the exit status (2: a
    refused command line, one line on stderr naming the flag)."""
    return usage.command(PROG, run_command, argv)


if __name__ == "__main__":
    sys.exit(main())
