"""Core engine benchmark: fit on synthetic data of the maze's shape, per stage, vs the oracle.

Data: a point agent in the unit square, 5,000 keypoints carrying 2,500 visual words; a percept is
the words of the keypoints in a square window around the agent (~36 words). The first action
component is a heading in [0, 1) turns; extra components are irrelevant. Entering the goal box
(top-right corner) gives reward 1 and ends the episode; gamma = 0.9. The hidden Q is therefore
piecewise constant in the joint space, as in the paper's task.

Prints a markdown table and appends it to BENCHMARKS.md. Usage:
    python benchmarks/bench_core.py [--sizes 1000 10000 100000] [--ref-max 10000]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import resource
import sys
import time

import jax
import numpy as np

import rljc_jax
from rljc_jax import Percepts, RLJCConfig, Transitions, fit
from rljc_jax.testing import reference


def synthetic(n: int, action_dim: int = 1, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    kp = rng.uniform(0, 1, (5000, 2))
    words = rng.integers(0, 2500, 5000)
    half = 0.043

    def sense(pos):
        inside = (np.abs(pos[:, None, :] - kp[None]) < half).all(-1)  # [m, 5000]
        k = 96  # more than any window holds at this density
        assert inside.sum(1).max() <= k
        order = np.argsort(~inside, axis=1, kind="stable")[:, :k]
        ids = np.where(np.take_along_axis(inside, order, 1), words[order], -1)
        return np.sort(ids, axis=1).astype(np.int32)

    pos = rng.uniform(0, 1, (n, 2))
    action = rng.uniform(0, 1, (n, action_dim)).astype(np.float32)
    theta = 2 * np.pi * action[:, 0]
    nxt = pos + 0.05 * np.stack([np.cos(theta), np.sin(theta)], 1) + rng.normal(0, 0.01, (n, 2))
    inside = ((nxt >= 0) & (nxt <= 1)).all(1)
    nxt = np.where(inside[:, None], nxt, pos)
    done = (nxt > 0.8).all(1)
    reward = done.astype(np.float32)
    chunks = lambda p: np.concatenate([sense(c) for c in np.array_split(p, max(1, len(p) // 2000))])  # noqa: E731
    return Transitions(Percepts(bits=chunks(pos)), action, reward, Percepts(bits=chunks(nxt)), done)


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def stage_totals(model):
    tot = {}
    for h in model.history:
        for k, v in h.stage_seconds.items():
            tot[k] = tot.get(k, 0.0) + v
    return tot


def bench(n, action_dim, ref_max, ref_iters):
    data = synthetic(n, action_dim)
    config = RLJCConfig(gamma=0.9, min_leaf_size=5)
    low, high = np.zeros(action_dim), np.ones(action_dim)
    jax.clear_caches()
    t = time.perf_counter()
    model = fit(data, config, low, high)
    cold = time.perf_counter() - t
    t = time.perf_counter()
    warm_model = fit(data, config, low, high)
    warm = time.perf_counter() - t
    assert warm_model.n_leaves == model.n_leaves
    st = stage_totals(warm_model)
    row = {
        "n": n,
        "a": action_dim,
        "leaves": model.n_leaves,
        "iters": len(model.history),
        "percept": model.n_percept_tests,
        "action": model.n_action_tests,
        "cold_s": cold,
        "warm_s": warm,
        "compile_s": cold - warm,
        "evaluate_s": st.get("evaluate", 0),
        "split_s": st.get("split", 0),
        "grow_s": st.get("grow", 0) + st.get("assign", 0),
        "rss_gb": peak_rss_gb(),
        "ref_s": None,
        "ref_ratio": None,
        "ref_iters": None,
    }
    if n <= ref_max:
        k = min(ref_iters, len(model.history) - 1)
        cfg = config.replace(max_iterations=k)
        t = time.perf_counter()
        ref = reference.fit(data, cfg, low, high)
        row["ref_s"] = time.perf_counter() - t
        t = time.perf_counter()
        fast = fit(data, cfg, low, high)
        fast_s = time.perf_counter() - t
        assert fast.n_leaves == ref.n_leaves, (fast.n_leaves, ref.n_leaves)
        row["ref_ratio"] = row["ref_s"] / fast_s
        row["ref_iters"] = k + 1
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--action-dims", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--ref-max", type=int, default=10000)
    ap.add_argument(
        "--ref-iters",
        type=int,
        default=3,
        help="outer iterations the oracle runs (it is slow); the ratio compares "
        "the same iterations of both",
    )
    ap.add_argument("--no-append", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for n in args.sizes:
        for a in args.action_dims:
            row = bench(n, a, args.ref_max, args.ref_iters)
            rows.append(row)
            print(row, flush=True)
    head = (
        "| n | a | leaves | iters | percept tests | action tests | total cold (s) | "
        "compile (s) | warm (s) | evaluate | split | grow + refine | peak RSS (GB) | "
        "oracle (s, iters) | oracle / JAX |"
    )
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        ref = f"{r['ref_s']:.1f} ({r['ref_iters']})" if r["ref_s"] is not None else "-"
        ratio = f"{r['ref_ratio']:.0f}x" if r["ref_ratio"] is not None else "-"
        lines.append(
            f"| {r['n']} | {r['a']} | {r['leaves']} | {r['iters']} | {r['percept']} | "
            f"{r['action']} | {r['cold_s']:.2f} | {r['compile_s']:.2f} | {r['warm_s']:.2f} | "
            f"{r['evaluate_s']:.2f} | {r['split_s']:.2f} | {r['grow_s']:.2f} | "
            f"{r['rss_gb']:.2f} | {ref} | {ratio} |"
        )
    table = "\n".join(lines)
    header = (
        f"\n## bench_core ({datetime.date.today()})\n\nMachine: {platform.platform()}, "
        f"{os.cpu_count()} CPUs, backend {jax.default_backend()}; python "
        f"{sys.version.split()[0]}, jax {jax.__version__}, numpy {np.__version__}, "
        f"rljc_jax {rljc_jax.__version__}. Stage columns: warm seconds summed over "
        "iterations (evaluate: grouping, FQI, residuals; split: the split search and its read; "
        "grow + refine: host growth and the dispatch of the refinement, whose device time "
        "lands in the next evaluate). The oracle runs the first iterations only (it is pure "
        "Python); the ratio compares the same iterations, warm JAX.\n\n"
    )
    print(header + table)
    if not args.no_append:
        with open(os.path.join(os.path.dirname(__file__), "..", "BENCHMARKS.md"), "a") as f:
            f.write(header + table + "\n")


if __name__ == "__main__":
    main()
