"""The forest's fit on the maze's position percepts at 10k, and what sorting the compatible
rows once per growth saves in the iterations between growths.

Run: ``.venv/bin/python benchmarks/bench_forest.py [--no-append]``. On the 10,000 random
interactions of ``rljc train`` (seed 0) seen as positions, it fits ``rj.fit_forest`` (10
trees, 40 FQI iterations, re-grown every 4) with the default split search (best cuts on
bootstraps, alpha 0.5) and with random cuts on all the data at alpha 0.9, each a cold fit
then a warm one in the same process, and splits the warm fit into its 10 growths and 30
value iterations. Then, on the warm random-cut forest's compatible rows at the next percepts,
it times ``forest.max_over_plan`` (from ``forest.max_plan``, what ``fit_forest`` makes once
per growth) against ``forest.max_over_rows``, which sorts inside every call (the same maxima,
checked), and prints the ratio. Prints a markdown table and
appends it to BENCHMARKS.md (machine, versions, date).
"""

from __future__ import annotations

import argparse
import sys
import time

import jax.numpy as jnp
import numpy as np
from _report import best_of, machine_line, publish  # benchmarks/ (run as scripts)

import rljc_jax as rj
from rljc_jax import forest as F
from rljc_jax.envs import collect_random, get_maze
from rljc_jax.experiments import train as T

BOX = dict(action_low=[0.0], action_high=[360.0])


def _fit(data, cuts: str):
    config = rj.FOREST_CONFIG.replace(alpha=0.9 if cuts == "random" else 0.5)
    kw = dict(cuts=cuts, bootstrap=cuts != "random", **BOX)
    t0 = time.perf_counter()
    rj.fit_forest(data, config, 10, **kw)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = rj.fit_forest(data, config, 10, **kw)
    warm = time.perf_counter() - t0
    grow = sum(h.seconds for h in model.history if h.rounds > 0)
    kept = [h.seconds for h in model.history if h.rounds == 0]
    return model, cold, warm, grow, float(np.mean(kept))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=10000)
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args(argv)
    params = get_maze("paper")
    data = T.real_transitions(*collect_random(T.data_keys(0)[0], params, args.n))
    rows = []
    for cuts in ("best", "random"):
        model, cold, warm, grow, kept = _fit(data, cuts)
        rows.append((cuts, model.n_leaves, cold, warm, grow, kept))
        print(f"{cuts} cuts: {model.n_leaves} leaves, cold {cold:.1f} s, warm {warm:.1f} s "
              f"(growths {grow:.1f} s, value iteration {kept:.3f} s)", flush=True)  # fmt: skip
    trees, values, cap, width, low, high, _ = model._static()
    rows_next, counts = F.forest_compatible(trees, None, jnp.asarray(data.next_obs.real),
                                            stack_cap=cap, width=width)  # fmt: skip
    plan = F.max_plan(trees, rows_next)
    planned = F.max_over_plan(values, plan, low, high)
    sorting = F.max_over_rows(trees, values, rows_next, low, high)
    np.testing.assert_allclose(np.asarray(planned[0]), np.asarray(sorting[0]), rtol=1e-6)
    t_sort = best_of(lambda: F.max_over_rows(trees, values, rows_next, low, high), 5)
    t_order = best_of(lambda: F.max_over_plan(values, plan, low, high), 5)
    t_make = best_of(lambda: F.max_plan(trees, rows_next), 5)
    head = ("| split search | leaves (10 trees) | cold fit (s) | warm fit (s) | 10 growths (s) "
            "| one value iteration (s) |\n|---|---|---|---|---|---|")  # fmt: skip
    body = "\n".join(f"| {c} cuts | {lv} | {co:.1f} | {w:.1f} | {g:.1f} | {k:.3f} |"
                     for c, lv, co, w, g, k in rows)  # fmt: skip
    ratio = (
        f"The max over the heading at the {args.n} next percepts (random-cut forest, rows of "
        f"{rows_next.shape[2]} leaves per tree): sorting inside the call {t_sort * 1e3:.1f} ms, "
        f"from the growth's plan {t_order * 1e3:.1f} ms ({t_sort / t_order:.1f}x; the "
        f"plan itself {t_make * 1e3:.1f} ms, once per growth); the same maxima."
    )
    setting = (
        f"Maze, position percepts, {args.n} random interactions (seed 0); `rj.fit_forest`, 10 "
        "trees, 40 FQI iterations, re-grown every 4; best cuts: bootstraps, alpha 0.5; random "
        "cuts: all the data, alpha 0.9."
    )
    publish("bench_forest", f"{machine_line()} {setting}\n\n{head}\n{body}\n\n{ratio}",
            not args.no_append)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
