"""The walks of a learnt model's policy: this checkout against a baseline commit and NumPy.

The maze's visual 10k random interactions (``bench_engine``'s ``visual-10k``), the paper's tree
(``rj.fit``, defaults) and a bagged forest (``rj.fit_bagged``, ``rj.BAGGED_CONFIG``, 10 trees),
both fitted once by this checkout and saved. Each version (a fresh subprocess; the baseline
from a git worktree) loads them and times one policy step: ``policy_fn`` on the visual words
of 1000 random positions (the sensor's output, given), jitted, best of 5 after a first call;
the greedy actions must be equal. The NumPy column is the oracle's compatible sets
(``rljc_jax.testing.reference.compatible_leaves``, loops) of the paper's tree on 100 of the
percepts, scaled to 1000. Rows alternate versions so that the shared machine's load hits them
alike: compare the ratios.

Usage: python benchmarks/bench_walk.py [--baseline-commit a31e04c] [--rounds 2] [--no-append]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

CHILD = r"""
import hashlib, json, sys, time
import jax, numpy as np
import rljc_jax as rj
words = np.load(sys.argv[1])["bits"]
out = {}
for name in ("tree", "forest"):
    model = rj.load(sys.argv[2 + (name == "forest")])
    policy = jax.jit(model.policy_fn())
    bits = jax.numpy.asarray(words)
    t = time.perf_counter(); a = np.asarray(policy(bits, None)); first = time.perf_counter() - t
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter(); jax.block_until_ready(policy(bits, None))
        best = min(best, time.perf_counter() - t)
    out[name] = {"first_s": first, "step_s": best,
                 "actions_sha": hashlib.sha256(a.tobytes()).hexdigest()[:12]}
print(json.dumps(out))
"""


def run_child(words: Path, tree: Path, forest: Path, pythonpath: str | None, cwd: Path) -> dict:
    from _report import run_child as run

    return run(CHILD, [words, tree, forest], pythonpath, cwd)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline-commit", default="a31e04c", help="the code to compare against")
    ap.add_argument("--rounds", type=int, default=2, help="runs of each version, alternated")
    ap.add_argument("--no-append", action="store_true")
    args = ap.parse_args(argv)

    import jax
    from _report import machine_line, publish
    from bench_engine import baseline_worktree, build

    import rljc_jax as rj
    from rljc_jax.envs import paper_maze
    from rljc_jax.envs.maze.dynamics import sample_free_positions
    from rljc_jax.experiments.config import TrainConfig
    from rljc_jax.experiments.train import build_sensor
    from rljc_jax.testing import reference

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        z = np.load(build("visual-10k", folder))
        P = lambda p: rj.Percepts(bits=z[p + "bits"])  # noqa: E731
        data = rj.Transitions(P("obs_"), z["action"], z["reward"], P("next_"), z["done"])
        box = dict(action_low=[0.0], action_high=[360.0])
        tree = rj.fit(data, rj.RLJCConfig(), **box)
        forest = rj.fit_bagged(data, rj.BAGGED_CONFIG, 10, **box)
        tree.save(folder / "tree.npz")
        forest.save(folder / "forest.npz")
        _, _, sense = build_sensor(TrainConfig())
        positions = sample_free_positions(jax.random.PRNGKey(3), paper_maze(), 1000)
        words = np.asarray(sense(positions).bits)
        np.savez(folder / "words.npz", bits=words)
        t = time.perf_counter()
        reference.compatible_leaves(tree.tree, words[:100], None)
        numpy_s = (time.perf_counter() - t) * 10
        base = baseline_worktree(args.baseline_commit, folder)
        runs = []
        try:
            for _ in range(args.rounds):
                for label, pythonpath in (("baseline", str(base)), ("checkout", None)):
                    r = run_child(folder / "words.npz", folder / "tree.npz",
                                  folder / "forest.npz", pythonpath, folder)  # fmt: skip
                    print(label, r, flush=True)
                    runs.append((label, r))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           capture_output=True)  # fmt: skip
    depth = tree.tree.depth()
    lines = [
        machine_line(),
        "",
        f"Maze, visual words, 10000 random interactions (seed 0): the paper's tree ({tree.n_leaves}"
        f" leaves, depth {depth}) and a bagged forest of 10 trees ({forest.n_leaves} leaves, "
        f"depth {max(forest.tree(b).depth() for b in range(forest.n_trees))}); one policy step "
        f"on the words of 1000 random free positions ({words.shape[1]} ids a row), jitted, best "
        f"of 5; baseline: commit {args.baseline_commit} (a git worktree), each run a fresh "
        f"process, versions alternated {args.rounds} times; NumPy: the oracle's compatible sets "
        f"of the tree on 100 percepts, x 10.",
        "",
        "| model | version | policy step (s, best run) | first call (s) | speed-up vs baseline | "
        "speed-up vs NumPy | actions checksum |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ("tree", "forest"):
        best = {v: min((r for lab, r in runs if lab == v), key=lambda r: r[name]["step_s"])[name]
                for v in ("baseline", "checkout")}  # fmt: skip
        for v in ("baseline", "checkout"):
            r = best[v]
            vs_numpy = f"{numpy_s / r['step_s']:.0f}x" if name == "tree" else ""
            lines.append(
                f"| {name} | {v} | {r['step_s']:.4f} | {r['first_s']:.2f} | "
                f"{best['baseline']['step_s'] / r['step_s']:.2f}x | {vs_numpy} | "
                f"{r['actions_sha']} |"
            )
    same = all(len({r[n]["actions_sha"] for _, r in runs}) == 1 for n in ("tree", "forest"))
    lines += ["", f"NumPy oracle, tree: {numpy_s:.2f} s per 1000 percepts. Actions equal across "
              f"the versions: {'yes' if same else 'NO'}."]  # fmt: skip
    publish("bench_walk", "\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
    main()
