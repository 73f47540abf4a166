"""Bagged fixed-point trees (``rj.fit_bagged``): this checkout against a baseline commit.

The maze's visual 10k random interactions (``bench_engine``'s ``visual-10k``, built once by this
checkout), ``rj.BAGGED_CONFIG``, ``T`` trees. Each (version, workers) runs in a fresh
subprocess without the persistent compilation cache: one cold fit (compilation included), then
one warm fit in the same process. Rows alternate so that the shared machine's load hits every
version alike; compare the ratios. The forests must be equal (leaves and a checksum of the
values), whatever the version and the number of worker threads.

Usage: python benchmarks/bench_bagging.py [--baseline-commit 952d846] [--trees 10]
       [--self-loops stay] [--no-append]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

CHILD = r"""
import hashlib, inspect, json, resource, sys, time
import numpy as np
import rljc_jax as rj
path, trees, workers, loops = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
z = np.load(path)
P = lambda p: rj.Percepts(bits=z[p + "bits"])
data = rj.Transitions(P("obs_"), z["action"], z["reward"], P("next_"), z["done"])
kw = {} if workers == "-" else {"workers": int(workers)}
if loops != "bootstrap":
    kw["self_loops"] = loops
fit = lambda: rj.fit_bagged(data, rj.BAGGED_CONFIG, trees, action_low=[0.0],
                            action_high=[360.0], **kw)
t = time.perf_counter(); forest = fit(); cold = time.perf_counter() - t
t = time.perf_counter(); again = fit(); warm = time.perf_counter() - t
assert np.array_equal(forest.values, again.values)
print(json.dumps({"leaves": int(forest.n_leaves), "cold_s": cold, "warm_s": warm,
                  "values_sha": hashlib.sha256(forest.values.tobytes()).hexdigest()[:12],
                  "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}))
"""


def run_child(path: Path, trees: int, workers: str, loops: str, pythonpath: str | None,
              cwd: Path) -> dict:  # fmt: skip
    from _report import run_child as run

    return run(CHILD, [path, trees, workers, loops], pythonpath, cwd)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline-commit", default="952d846", help="the code to compare against")
    ap.add_argument("--trees", type=int, default=10)
    ap.add_argument("--self-loops", default="bootstrap", choices=["bootstrap", "stay"],
                    help="fit_bagged(self_loops=...); 'stay': a baseline that has it")  # fmt: skip
    ap.add_argument("--no-append", action="store_true")
    args = ap.parse_args(argv)

    import jax
    from _report import publish
    from bench_engine import baseline_worktree, build

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = build("visual-10k", folder)
        base = baseline_worktree(args.baseline_commit, folder)
        runs = [("baseline", str(base), "-"), ("checkout, 1 worker", None, "1"),
                ("checkout, 2 workers", None, "2")]  # fmt: skip
        rows = []
        try:
            for label, pythonpath, workers in runs:
                r = run_child(path, args.trees, workers, args.self_loops, pythonpath, folder)
                print(label, r, flush=True)
                rows.append((label, r))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           capture_output=True)  # fmt: skip
    b = rows[0][1]
    lines = [
        f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, backend "
        f"{jax.default_backend()}; python {platform.python_version()}, jax {jax.__version__}. "
        f"Maze, visual words, 10000 random interactions (seed 0), `rj.fit_bagged`, "
        f"`rj.BAGGED_CONFIG`, {args.trees} trees, self_loops={args.self_loops!r}; baseline: "
        f"commit {args.baseline_commit} (a git worktree), each row a fresh process without the "
        f"persistent compilation cache: cold = the first fit, warm = a second fit in the same "
        f"process.",
        "",
        "| version | leaves | values checksum | cold fit (s) | warm fit (s) | cold speed-up | "
        "warm speed-up | peak RSS (GB) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, r in rows:
        lines.append(
            f"| {label} | {r['leaves']} | {r['values_sha']} | {r['cold_s']:.1f} | "
            f"{r['warm_s']:.1f} | {b['cold_s'] / r['cold_s']:.2f}x | "
            f"{b['warm_s'] / r['warm_s']:.2f}x | {r['peak_rss_gb']:.2f} |"
        )
    same = len({(r["leaves"], r["values_sha"]) for _, r in rows}) == 1
    lines += ["", f"Forests equal across the rows: {'yes' if same else 'NO'}."]
    publish("bench_bagging", "\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
    main()
