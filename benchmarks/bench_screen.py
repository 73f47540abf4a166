"""What the action screen (``rj.screen_actions``) keeps, and what it costs, on issue 11's tasks.

Run: ``.venv/bin/python benchmarks/bench_screen.py [--no-append] [--seeds 0 1 2] [--quick]``.
Per task and data seed (10,000 random interactions, as ``rljc scaling-actions``):

- ``cube d + 1``: the hypercube of dimension ``d`` with one more action component drawn
  uniformly in ``[-1, 1]`` and ignored by the dynamics (every cube component matters);
- ``maze visual a`` / ``maze position a``: family 2, ``(heading, length, ignored ...)``,
  so components ``0, 1`` matter and ``2 .. a - 1`` do not.

It prints, per row, the components kept, the largest p-value of a relevant component, the
smallest of an ignored one, the screen's seconds (pilot fit, cell trees, permutations; cold:
one process, the kernels compile on the first row of each shape), and whether the screen kept
exactly the relevant components; appends the table to BENCHMARKS.md and writes the rows to
``--json``. The statistic itself is tested against NumPy loops (``tests/test_screen.py``);
this benchmark measures the decisions.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _report import machine_line, publish  # benchmarks/ (run as scripts)

import rljc_jax as rj
from rljc_jax.envs import hypercube as hc
from rljc_jax.envs.maze import action_bounds
from rljc_jax.experiments import scaling_maze as sm
from rljc_jax.experiments.config import TrainConfig
from rljc_jax.experiments.scaling_cube import cube_data

N = 10_000


def _cube_task(d: int, seed: int):
    data = cube_data(hc.make_cube(d), N, seed)
    extra = np.random.default_rng(1000 + seed).uniform(-1.0, 1.0, (N, 1)).astype(np.float32)
    action = np.concatenate([np.asarray(data.action), extra], axis=1)
    data = rj.Transitions(data.obs, action, data.reward, data.next_obs, data.done)
    box = dict(action_low=[-1.0] * (d + 1), action_high=[1.0] * (d + 1))
    return data, rj.RLJCConfig(gamma=hc.GAMMA, seed=seed), box, tuple(range(d))


def _maze_task(a: int, seed: int, percepts: str):
    data = sm.maze_data(a, N, seed, percepts)
    low, high = action_bounds(a)
    config = TrainConfig().rljc_config().replace(seed=seed)
    return data, config, dict(action_low=low, action_high=high), (0, 1)


def tasks(quick: bool):
    cube = (2,) if quick else (1, 2, 4, 8)
    maze = (3,) if quick else (3, 8)
    yield from ((f"cube {d} + 1", lambda s, d=d: _cube_task(d, s)) for d in cube)
    for percepts in ("position", "visual"):
        yield from (
            (f"maze {percepts} {a}", lambda s, a=a, p=percepts: _maze_task(a, s, p)) for a in maze
        )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--quick", action="store_true", help="one task per family")
    p.add_argument("--json", type=Path, default=Path("out/bench_screen.json"))
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args(argv)
    rows = []
    for name, make in tasks(args.quick):
        for seed in args.seeds:
            data, config, box, relevant = make(seed)
            t0 = time.perf_counter()
            screen = rj.screen_actions(data, config, **box)
            seconds = time.perf_counter() - t0
            pv = np.asarray(screen.p_values)
            ignored = [j for j in range(pv.size) if j not in relevant]
            rows.append({
                "task": name, "seed": seed, "kept": list(screen.columns),
                "relevant": list(relevant), "p_values": pv.tolist(),
                "max_p_relevant": float(pv[list(relevant)].max()),
                "min_p_ignored": float(pv[ignored].min()) if ignored else None,
                "cells": list(screen.cells), "seconds": round(seconds, 2),
                "exact": tuple(screen.columns) == relevant,
            })  # fmt: skip
            r = rows[-1]
            print(f"{name} seed {seed}: kept {r['kept']}, max p relevant "
                  f"{r['max_p_relevant']:.2g}, min p ignored {r['min_p_ignored']:.2g}, "
                  f"{seconds:.1f} s", flush=True)  # fmt: skip
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"n": N, "alpha": 0.01, "rows": rows}, indent=1))
    lines = [
        f"{machine_line()} {N} random interactions per task; `rj.screen_actions` at its "
        "defaults (alpha 0.01, 4 bins, 64 permutations), the paper's tree as the pilot; "
        "seconds cold in one process (the first row of each shape compiles).",
        "",
        "| task | seed | kept | relevant | max p, relevant | min p, ignored | cells (min-max) "
        "| seconds | exactly the relevant |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['seed']} | {r['kept']} | {r['relevant']} | "
            f"{r['max_p_relevant']:.2g} | {r['min_p_ignored']:.2g} | "
            f"{min(r['cells'])}-{max(r['cells'])} | {r['seconds']:.1f} | "
            f"{'yes' if r['exact'] else '**no**'} |"
        )
    exact = sum(r["exact"] for r in rows)
    lines += ["", f"Exactly the relevant components kept in {exact} of {len(rows)} screens."]
    publish("bench_screen", "\n".join(lines), append=not args.no_append)
    return 0 if exact == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
