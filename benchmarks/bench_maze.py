"""Maze simulator speed: JAX (after compilation) vs a plain NumPy loop doing the same moves.

Run: ``.venv/bin/python benchmarks/bench_maze.py [--no-append]``. Prints a markdown table and
appends it to BENCHMARKS.md (machine, versions, date). The NumPy loops are timed on fewer moves
and extrapolated linearly; the table says how many.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _report import best_of  # benchmarks/ (run as scripts)

from rljc_jax.envs.maze import (
    collect_random,
    paper_maze,
    random_policy,
    rollout,
    sample_free_positions,
)
from rljc_jax.envs.maze.ground_truth import _solve_fine, fine_reference
from rljc_jax.testing import maze_reference as ref


def numpy_moves(n_moves, params, rng):
    """n_moves random-heading moves from uniform free positions with the NumPy oracle."""
    walls, exits = np.asarray(params.walls), np.asarray(params.exits)
    t0 = time.perf_counter()
    for _ in range(n_moves):
        while True:
            pos = rng.random(2).astype(np.float32)
            in_exit = any(a <= pos[0] <= c and b <= pos[1] <= d for a, b, c, d in exits.tolist())
            if not in_exit:
                break
        ref.step(pos, rng.uniform(0, 360), rng.standard_normal(2), walls, exits, 0.05, 0.01)
    return time.perf_counter() - t0


def numpy_episodes(n_episodes, horizon, params, rng):
    walls, exits = np.asarray(params.walls), np.asarray(params.exits)
    t0 = time.perf_counter()
    for _ in range(n_episodes):
        pos = np.array([0.3, 0.3], np.float32)
        for _ in range(horizon):
            pos, _, done = ref.step(
                pos, rng.uniform(0, 360), rng.standard_normal(2), walls, exits, 0.05, 0.01
            )
            if done:
                pos = np.array([0.3, 0.3], np.float32)  # keep stepping: same work per move
    return time.perf_counter() - t0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    args = parser.parse_args(argv)
    params = paper_maze()
    rng = np.random.default_rng(0)
    rows = []

    # 1. collect_random, 10k transitions
    key = jax.random.PRNGKey(0)
    collect_random(key, params, 10_000)
    t_jax = best_of(lambda: collect_random(key, params, 10_000), 5)
    n_np = 2_000
    t_np = numpy_moves(n_np, params, rng) * (10_000 / n_np)
    rows.append(("collect_random, 10k transitions", t_jax, 0.1, t_np, f"{n_np} moves"))

    # 2. 10k closed-loop episodes of 100 steps
    starts = sample_free_positions(jax.random.PRNGKey(1), params, 10_000)

    def run_random():
        return rollout(key, params, random_policy, starts, 100, policy_takes_key=True)

    run_random()
    t_rand = best_of(run_random)
    n_ep = 100
    t_np_ep = numpy_episodes(n_ep, 100, params, rng) * (10_000 / n_ep)
    rows.append(
        (
            "rollout 10k x 100 steps, random headings",
            t_rand,
            5.0,
            t_np_ep,
            f"{n_ep} episodes x 100 steps",
        )
    )

    # 3. fine reference (100 x 100 grid, 64 headings, 16 noise samples)
    t0 = time.perf_counter()
    reference = fine_reference(params)
    t_first = time.perf_counter() - t0
    settings = (100, 64, 16, 0.9, 1e-3, 1000, 0)
    t_ref = best_of(lambda: _solve_fine(params, *settings), 2)
    n_pts = 20  # of 10,000 grid points, each 64 x 16 moves; VI sweeps not included
    walls, exits = np.asarray(params.walls), np.asarray(params.exits)
    t0 = time.perf_counter()
    for _ in range(n_pts):
        p = rng.random(2).astype(np.float32)
        for k in range(64):
            for _ in range(16):
                ref.step(p, 360.0 * k / 64, rng.standard_normal(2), walls, exits, 0.05, 0.01)
    t_np_ref = (time.perf_counter() - t0) * (10_000 / n_pts)
    rows.append(
        (
            f"fine reference 100x100x64x16 ({reference.iterations} sweeps)",
            t_ref,
            30.0,
            t_np_ref,
            f"{n_pts} points' moves, no sweeps",
        )
    )

    # 4. rollout with the reference policy (64 headings, wall checks per step)
    def run_ref():
        return rollout(key, params, reference.policy, starts, 100)

    res = run_ref()
    t_refpol = best_of(run_ref)
    rows.append(("rollout 10k x 100 steps, reference policy", t_refpol, 5.0, float("nan"), "-"))
    success = float(jnp.mean(res.success))
    ret = float(jnp.mean(res.discounted_return))

    lines = [
        "| task | JAX (s) | target (s) | NumPy loop (s, extrap.) | NumPy measured on | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for name, tj, target, tn, note in rows:
        ratio = f"{tn / tj:.0f}x" if np.isfinite(tn) else "-"
        tn_s = f"{tn:.2f}" if np.isfinite(tn) else "-"
        lines.append(f"| {name} | {tj:.4f} | {target} | {tn_s} | {note} | {ratio} |")
    table = "\n".join(lines)
    info = (
        f"Machine: `{' '.join(platform.uname())}`, {os.cpu_count()} CPUs, device "
        f"{jax.devices()[0].platform}. Versions: jax {jax.__version__}, numpy {np.__version__}, "
        f"python {sys.version.split()[0]}. Date: {datetime.date.today().isoformat()}.\n"
        f"Fine reference first call (compile + solve): {t_first:.1f} s. Reference policy on "
        f"paper_maze, 10k starts, horizon 100: success {success:.4f}, mean discounted "
        f"return {ret:.2f}. Times are the best of 2-5 runs after compilation."
    )
    text = f"\n## bench_maze ({datetime.date.today().isoformat()})\n\n{info}\n\n{table}\n"
    print(text)
    if not args.no_append:
        path = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"
        if not path.exists():
            path.write_text("# Benchmarks\n")
        with path.open("a") as f:
            f.write(text)


if __name__ == "__main__":
    main()
