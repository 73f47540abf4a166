"""How RLJC's fit time and classes grow with the action's dimensionality (issue 11's target:
no faster than linearly in ``d`` on the hypercube at a fixed data size).

Run: ``.venv/bin/python benchmarks/bench_actions.py [--no-append] [--dims 1 2 4 8]``. On the
hypercube's 10,000 random interactions (seed 0) it times, per ``d``, a warm ``rj.fit`` (the
paper's settings: one tree, to its fixed point) and a warm short forest (10 trees, 4 FQI
iterations: one growth and three value iterations, the two kinds of iteration of
``fit_forest``), each the best of two fits after a cold one in the same process; prints a
markdown table with the growth exponents (least-squares slope of log seconds and log classes
against log d) and appends it to BENCHMARKS.md (machine, versions, date). The NumPy oracle of
the engine (``rljc_jax.testing.reference``) is timed on the first iterations of the d = 1 tree
in ``bench_core``; this benchmark compares RLJC with itself across ``d``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from _report import machine_line, publish  # benchmarks/ (run as scripts)

import rljc_jax as rj
from rljc_jax.envs import hypercube as hc
from rljc_jax.experiments.scaling_cube import cube_data


def _best_warm(fit, repeats: int = 2):
    t0 = time.perf_counter()
    model = fit()
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model = fit()
        warm.append(time.perf_counter() - t0)
    return model, cold, min(warm)


def _slope(ds, ys) -> float:
    return float(np.polyfit(np.log(ds), np.log(ys), 1)[0])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dims", type=int, nargs="+", default=[1, 2, 4, 8])
    p.add_argument("--n", type=int, default=10000)
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args(argv)
    rows = []
    for d in args.dims:
        data = cube_data(hc.make_cube(d), args.n, 0)
        box = dict(action_low=[-1.0] * d, action_high=[1.0] * d)
        tree, t_cold, t_warm = _best_warm(
            lambda: rj.fit(data, rj.RLJCConfig(gamma=hc.GAMMA), **box)  # noqa: B023
        )
        config = rj.FOREST_CONFIG.replace(gamma=hc.GAMMA)
        forest, f_cold, f_warm = _best_warm(
            lambda: rj.fit_forest(data, config, 10, iterations=4, **box)  # noqa: B023
        )
        grow = forest.history[0].seconds
        value = float(np.mean([h.seconds for h in forest.history[1:]]))
        rows.append(
            (d, tree.n_leaves, t_cold, t_warm, forest.n_leaves, f_cold, f_warm, grow, value)
        )
        print(f"d {d}: tree {tree.n_leaves} classes {t_warm:.2f} s warm; forest "
              f"{forest.n_leaves} classes {f_warm:.2f} s warm (growth {grow:.2f} s, value "
              f"iteration {value:.2f} s)", flush=True)  # fmt: skip
    ds = [r[0] for r in rows]
    head = ("| d | tree classes | tree cold (s) | tree warm (s) | forest classes | forest cold (s) "
            "| forest warm (s) | forest growth (s) | forest value iteration (s) |\n"
            "|---|---|---|---|---|---|---|---|---|")  # fmt: skip
    body = "\n".join(
        f"| {d} | {tl} | {tc:.2f} | {tw:.2f} | {fl} | {fc:.2f} | {fw:.2f} | {g:.2f} | {v:.2f} |"
        for d, tl, tc, tw, fl, fc, fw, g, v in rows
    )
    multi = [i for i, d in enumerate(ds) if d >= 2]
    exps = (
        f"Growth exponents in d (slope of log against log d, d = {ds[0]}-{ds[-1]}): tree classes "
        f"{_slope(ds, [r[1] for r in rows]):.2f}, tree warm seconds "
        f"{_slope(ds, [r[3] for r in rows]):.2f}, forest classes "
        f"{_slope(ds, [r[4] for r in rows]):.2f}, forest warm seconds "
        f"{_slope(ds, [r[6] for r in rows]):.2f}"
    )
    if len(multi) >= 2:
        sub = [rows[i] for i in multi]
        sd = [r[0] for r in sub]
        exps += (f"; over d >= 2 (several components: candidates and ascent): forest warm "
                 f"seconds {_slope(sd, [r[6] for r in sub]):.2f}, forest value iteration "
                 f"{_slope(sd, [r[8] for r in sub]):.2f}")  # fmt: skip
    exps += "."
    setting = (
        f"Hypercube, {args.n} random interactions, seed 0; tree: `rj.fit`, paper settings; "
        "forest: 10 trees, 4 FQI iterations (one growth, three value iterations); warm = best of "
        "two fits after a cold one."
    )
    publish("bench_actions", f"{machine_line()} {setting}\n\n{head}\n{body}\n\n{exps}",
            not args.no_append)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
