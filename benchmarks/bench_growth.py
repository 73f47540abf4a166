"""The re-grown forest's fit (``rj.fit_forest``) on the maze's visual words: this checkout against
a baseline commit, and one tree's growth against the NumPy oracle.

Datasets: ``bench_engine``'s ``visual-10k`` and ``visual-40k`` (random interactions, seed 0, the
default sensor). Each version (a fresh subprocess without the compilation cache; the baseline
from a git worktree) fits ``rj.fit_forest(data, rj.FOREST_CONFIG, T, iterations=5,
regrow_every=4)`` twice, cold then warm: two growths (on the rewards, then on the targets of four
FQI iterations) and three value iterations between them. The forests must be equal (a checksum
of the tree arrays). Versions alternate, so the shared machine's load hits both alike: compare
the ratios. NumPy: ``rljc_jax.testing.reference.fit`` on the first 200 interactions of
``visual-10k`` taken as terminal with the targets ``10 r + cos(heading)`` (terminal: FQI's
targets are the rewards, so this is one growth on fixed targets), against the checkout's
one-tree growth of the same. The two trees have as many leaves; their tests can differ where
two candidates of one class tie (a word present in exactly the samples of an action interval:
float32 scores against the oracle's float64).

Usage: python benchmarks/bench_growth.py [--baseline-commit d2aa538] [--no-append]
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
import numpy as np
import rljc_jax as rj
z = np.load(sys.argv[1]); n_trees = int(sys.argv[2])
P = lambda p: rj.Percepts(bits=z[p + "bits"])
data = rj.Transitions(P("obs_"), z["action"], z["reward"], P("next_"), z["done"])
fit = lambda: rj.fit_forest(data, rj.FOREST_CONFIG, n_trees, iterations=5, regrow_every=4,
                            action_low=[0.0], action_high=[360.0])
t = time.perf_counter(); fit(); cold = time.perf_counter() - t
t = time.perf_counter(); m = fit(); warm = time.perf_counter() - t
sha = hashlib.sha256(b"".join(np.ascontiguousarray(m.arrays[k]).tobytes()
                              for k in sorted(m.arrays))).hexdigest()[:12]
grow = sum(h.seconds for h in m.history if h.rounds > 0)
print(json.dumps({"cold_s": cold, "warm_s": warm, "growth_s": grow, "leaves": int(m.n_leaves),
                  "rounds": [h.rounds for h in m.history if h.rounds > 0], "sha": sha}))
"""

SETS = (("visual-10k", 10), ("visual-40k", 4))


def numpy_row(path: Path, n: int = 200) -> dict:
    """One tree's growth on fixed targets: the NumPy oracle against this checkout."""
    import rljc_jax as rj
    from rljc_jax.testing import reference

    z = np.load(path)
    P = lambda p: rj.Percepts(bits=z[p + "bits"][:n])  # noqa: E731
    # dense targets that both kinds of test explain: the reward and the heading's cosine
    y = 10 * z["reward"][:n] + np.cos(np.radians(z["action"][:n, 0]))
    data = rj.Transitions(P("obs_"), z["action"][:n], y.astype(np.float32), P("next_"),
                          np.ones(n, bool))  # fmt: skip
    box = dict(action_low=[0.0], action_high=[360.0])
    t = time.perf_counter()
    ref = reference.fit(data, rj.FOREST_CONFIG, **box)
    numpy_s = time.perf_counter() - t

    def grow():
        return rj.fit_forest(data, rj.FOREST_CONFIG, 1, iterations=1, bootstrap=False, **box)

    grow()
    t = time.perf_counter()
    tree = grow().tree(0)
    jax_s = time.perf_counter() - t
    return {
        "n": n,
        "leaves": tree.n_leaves,
        "numpy_leaves": ref.tree.n_leaves,
        "numpy_s": numpy_s,
        "jax_s": jax_s,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline-commit", default="d2aa538", help="the code to compare against")
    ap.add_argument("--no-append", action="store_true")
    args = ap.parse_args(argv)

    from _report import machine_line, publish, run_child
    from bench_engine import baseline_worktree, build

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        paths = {name: build(name, folder) for name, _ in SETS}
        oracle = numpy_row(paths["visual-10k"])
        print("numpy", oracle, flush=True)
        base = baseline_worktree(args.baseline_commit, folder)
        runs = {}
        try:
            for name, n_trees in SETS:
                for label, pythonpath in (("baseline", str(base)), ("checkout", None)):
                    r = run_child(CHILD, [paths[name], n_trees], pythonpath, folder,
                                  label=f"{name} {label}")  # fmt: skip
                    print(name, label, r, flush=True)
                    runs[name, label] = r
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           capture_output=True)  # fmt: skip
    lines = [
        machine_line(),
        "",
        "`rj.fit_forest(data, rj.FOREST_CONFIG, T, iterations=5, regrow_every=4)` on the maze's "
        "visual words (random interactions, seed 0, window 192): two growths and three value "
        f"iterations; baseline: commit {args.baseline_commit} (a git worktree); each version in "
        "a fresh process without the compilation cache, a cold fit then a warm one.",
        "",
        "| dataset | trees | version | warm fit (s) | of which growths (s) | cold fit (s) | "
        "rounds per growth | leaves | speed-up (warm) | forest checksum |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, n_trees in SETS:
        old = runs[name, "baseline"]
        for label in ("baseline", "checkout"):
            r = runs[name, label]
            lines.append(
                f"| {name} | {n_trees} | {label} | {r['warm_s']:.1f} | {r['growth_s']:.1f} | "
                f"{r['cold_s']:.1f} | {r['rounds']} | {r['leaves']} | "
                f"{old['warm_s'] / r['warm_s']:.2f}x | {r['sha']} |"
            )
    o = oracle
    lines += [
        "",
        f"NumPy oracle (`testing.reference.fit`, loops), one tree grown on `10 r + cos(heading)` "
        f"of the first {o['n']} interactions of visual-10k (terminal): {o['numpy_s']:.1f} s; this "
        f"checkout's one-tree growth of the same: {o['jax_s']:.3f} s "
        f"(**{o['numpy_s'] / o['jax_s']:.0f}x**; leaves {o['numpy_leaves']} / {o['leaves']}).",
    ]
    publish("bench_growth", "\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
    main()
