"""``rljc scaling-cube``: how RLJC scales with the dimensionality of the action on a task where
every component matters (issue 11, family 1: ``rljc_jax.envs.hypercube``), against neural
fitted Q, a batch actor-critic and FQI + Extra-Trees on the same data.

For each dimension ``d`` and data seed, ``n`` random interactions (uniform starts outside the
goal, uniform actions in ``[-1, 1]^d``) are collected once; every learner fits them and is
scored in closed loop (``hypercube.evaluate``: 0 = the uniform random policy, 1 = the
reference). RLVC gets its own ``n`` interactions whose actions are drawn from the ``2^d``
corners ``{-1, 1}^d`` (its Q table has ``2^d`` columns). Recorded per run: normalized score,
success, the model's size (joint classes, or parameters for the networks), action tests per
component (the joint trees), fit seconds, the cost of one greedy action (microseconds, the
compiled policy on 1,000 percepts), and bytes.

Runs are appended to ``results.json`` as they finish (``--resume`` skips the finished ones);
``scaling.png`` plots score, size and seconds against ``d``, one line per learner.

Usage::

    rljc scaling-cube --dims 1 2 4 8 --n 10000 --seeds 0 1 2 --out out/scaling_cube
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import rljc_jax as rj
from rljc_jax.envs import hypercube as hc
from rljc_jax.experiments.train import real_transitions
from rljc_jax.io import check_writable, write_json
from rljc_jax.tree import ACTION

__all__ = ["LEARNERS", "cube_data", "run_learner", "run", "plot", "main"]

PROG = "rljc scaling-cube"
LEARNERS = ("rljc", "rljc-forest", "rlvc", "nfq", "nfqca", "fqi-extra-trees")


def cube_data(params: hc.CubeParams, n: int, seed: int) -> rj.Transitions:
    """The ``n`` random interactions of a run."""
    return real_transitions(*hc.collect_random(jax.random.PRNGKey(seed), params, n))


def _corners(d: int) -> np.ndarray:
    """``float32[2^d, d]``: the actions ``{-1, 1}^d`` of RLVC."""
    bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1
    return (2.0 * bits - 1.0).astype(np.float32)


def _rlvc_data(params, n: int, seed: int):
    """``n`` interactions from the same starts as :func:`cube_data` with uniform corner actions
    (``int32`` ids into the returned ``corners``)."""
    k_pos = jax.random.split(jax.random.PRNGKey(seed), 3)[0]  # collect_random's starts
    pos = hc.sample_outside(k_pos, params, n)
    corners = _corners(params.d)
    idx = jax.random.randint(jax.random.PRNGKey(seed + 7919), (n,), 0, 2**params.d)
    nxt, reward, done = hc.step_batch(jax.random.split(jax.random.PRNGKey(seed + 104729), n),
                                      pos, jnp.asarray(corners)[idx], params)  # fmt: skip
    return real_transitions(pos, idx, reward, nxt, done), corners


def _action_tests(model, d: int) -> list[int] | None:
    """Action tests per component of a joint tree or forest (None for other models)."""
    if isinstance(model, rj.RLJCForest):
        trees = [model.tree(b) for b in range(model.n_trees)]
    elif isinstance(model, rj.RLJCModel):
        trees = [model.tree]
    else:
        return None
    out = [0] * d
    for t in trees:
        kind, index = t.kind[: t.n_nodes], t.index[: t.n_nodes]
        for i in range(d):
            out[i] += int(np.sum((kind == ACTION) & (index == i)))
    return out


def _greedy_cost_us(policy, d: int) -> float:
    x = jax.random.uniform(jax.random.PRNGKey(0), (1000, d))
    jax.block_until_ready(policy(x))
    t = time.perf_counter()
    jax.block_until_ready(policy(x))
    return (time.perf_counter() - t) / 1000 * 1e6


def run_learner(learner: str, d: int, n: int, seed: int, settings: dict) -> dict:
    """Fit and score one learner on one task; a ``results.json`` row."""
    params = hc.make_cube(d, step=settings["step"], noise=settings["noise"])
    low, high = [-1.0] * d, [1.0] * d
    config = rj.RLJCConfig(gamma=hc.GAMMA, seed=seed)
    t0 = time.perf_counter()
    if learner == "rlvc":
        data, corners = _rlvc_data(params, n, seed)
        model = rj.fit_rlvc(data, corners.shape[0], config)
        pf, table = model.policy_fn(), jnp.asarray(corners)

        def policy(x):
            return table[pf(None, x)]
    else:
        data = cube_data(params, n, seed)
        if learner == "rljc":
            model = rj.fit(data, config, action_low=low, action_high=high)
        elif learner == "rljc-forest":
            model = rj.fit_forest(data, rj.FOREST_CONFIG.replace(seed=seed, gamma=hc.GAMMA),
                                  settings["forest_trees"],
                                  iterations=settings["forest_iterations"], action_low=low,
                                  action_high=high)  # fmt: skip
        elif learner == "nfq":
            from rljc_jax.baselines import fit_neural_fq

            model = fit_neural_fq(data, gamma=hc.GAMMA, iterations=settings["neural_iterations"],
                                  n_samples=settings["nfq_samples"], action_low=low,
                                  action_high=high, seed=seed)  # fmt: skip
        elif learner == "nfqca":
            from rljc_jax.baselines import fit_actor_critic

            model = fit_actor_critic(data, gamma=hc.GAMMA,
                                     iterations=settings["neural_iterations"], action_low=low,
                                     action_high=high, seed=seed)  # fmt: skip
        elif learner == "fqi-extra-trees":
            from rljc_jax.baselines import fit_extra_trees

            model = fit_extra_trees(data, gamma=hc.GAMMA, iterations=settings["et_iterations"],
                                    n_trees=settings["et_trees"], fqi_actions=64,
                                    policy_actions=256, action_low=low, action_high=high,
                                    seed=seed)  # fmt: skip
        else:
            raise ValueError(f"unknown learner {learner!r}; known {LEARNERS}")
        pf = model.policy_fn()

        def policy(x):
            return pf(None, x)

    seconds = time.perf_counter() - t0
    policy = jax.jit(policy)
    ev = hc.evaluate(policy, params, n_starts=settings["n_eval_starts"],
                     horizon=settings["horizon"], seed=seed)  # fmt: skip
    per = _action_tests(model, d)
    return {
        "learner": learner, "d": d, "n": n, "seed": seed,
        "normalized_score": ev.score, "success_rate": ev.success_rate,
        "size": int(model.n_leaves), "bytes": int(model.nbytes),
        "action_tests_per_component": per,
        "fit_seconds": round(seconds, 2),
        "greedy_us": round(_greedy_cost_us(policy, d), 2),
    }  # fmt: skip


DEFAULTS = {"step": 0.1, "noise": 0.01, "forest_trees": 10, "forest_iterations": 30,
            "neural_iterations": 30, "nfq_samples": 64, "et_trees": 50, "et_iterations": 30,
            "n_eval_starts": 1000, "horizon": 50}  # fmt: skip


def run(dims, n: int, seeds=(0,), learners=LEARNERS, out="out/scaling_cube",
        resume: bool = False, settings: dict | None = None) -> list[dict]:  # fmt: skip
    """Every (seed, d, learner) run, appended to ``out/results.json``."""
    settings = {**DEFAULTS, **(settings or {}), "n": int(n)}
    for learner in learners:
        if learner not in LEARNERS:
            raise ValueError(f"unknown learner {learner!r}; known {LEARNERS}")
    if not dims or min(dims) < 1:
        raise ValueError(f"dims must be >= 1, got {dims}")
    folder = check_writable(out)
    path = folder / "results.json"
    rows = []
    if resume and path.exists():
        saved = json.loads(path.read_text())
        if saved.get("settings") != settings:
            raise ValueError(f"--resume: {path} was made with other settings")
        rows = saved["runs"]
    done = {(r["learner"], r["d"], r["seed"]) for r in rows}
    for seed in seeds:
        for d in dims:
            for learner in learners:
                if (learner, d, seed) in done:
                    continue
                row = run_learner(learner, int(d), int(n), int(seed), settings)
                rows.append(row)
                write_json(path, {"settings": settings, "runs": rows})
                print(f"{learner:>16} d {d} seed {seed}: score {row['normalized_score']:.3f} "
                      f"success {row['success_rate']:.3f} size {row['size']} "
                      f"fit {row['fit_seconds']:.1f} s greedy {row['greedy_us']:.1f} us",
                      flush=True)  # fmt: skip
    plot(rows, folder / "scaling.png")
    return rows


def plot(rows: list[dict], path: Path):
    """Score, size and fit seconds against ``d``, one line per learner (means over seeds)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    for learner in LEARNERS:
        rs = [r for r in rows if r["learner"] == learner]
        if not rs:
            continue
        ds = sorted({r["d"] for r in rs})
        for ax, key in zip(axes, ("normalized_score", "size", "fit_seconds"), strict=True):
            ax.plot(ds, [np.mean([r[key] for r in rs if r["d"] == d]) for d in ds], "o-",
                    label=learner)  # fmt: skip
    for ax, title in zip(axes, ("normalized score", "model size (leaves / parameters)",
                                "fit seconds"), strict=True):  # fmt: skip
        ax.set_xlabel("action components d")
        ax.set_title(title)
    axes[1].set_yscale("log")
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--dims", type=int, nargs="+", default=[1, 2, 3, 4, 6, 8])
    p.add_argument("--n", type=int, default=10000, help="random interactions per task")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    for k, v in DEFAULTS.items():
        p.add_argument("--" + k.replace("_", "-"), type=type(v), default=v)
    p.add_argument("--resume", action="store_true", help="skip the runs already in results.json")
    p.add_argument("--out", default="out/scaling_cube", help="output folder")
    args = p.parse_args(argv)
    settings = {k: getattr(args, k) for k in DEFAULTS}
    try:
        run(args.dims, args.n, args.seeds, args.learners, args.out, args.resume, settings)
    except (ValueError, ImportError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}/results.json and {args.out}/scaling.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
