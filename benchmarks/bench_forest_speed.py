"""``rj.fit_forest`` of this checkout against a baseline commit, each fit in a fresh process.

Datasets (built once by this checkout, ``bench_engine.build``): the maze's random interactions
through the visual sensor (``visual-10k``: 10 trees, 40 FQI iterations, the defaults) and as
positions (``position-10k``: the README's recipe for real-valued percepts, 30 random-cut trees
on all the data, alpha 0.9, blocked moves valued as staying). Each (version, dataset) runs in a
fresh subprocess without the persistent compilation cache: a cold fit (compilation included),
then a warm one; the versions alternate, ``--rounds`` times, so that the shared machine's load
hits both alike: compare the ratios. The warm visual forests are scored in closed loop on the
maze by this checkout (score, success; the ``rljc train`` evaluation).

Usage: python benchmarks/bench_forest_speed.py [--baseline-commit c411361] [--rounds 1]
       [--datasets visual-10k position-10k] [--no-append]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

CHILD = r"""
import hashlib, json, sys, time
import numpy as np
import rljc_jax as rj
path, name, out = sys.argv[1], sys.argv[2], sys.argv[3]
z = np.load(path)
key = "bits" if "obs_bits" in z else "real"
P = lambda p: rj.Percepts(**{key: z[p + key]})
data = rj.Transitions(P("obs_"), z["action"], z["reward"], P("next_"), z["done"])
box = dict(action_low=[0.0], action_high=[360.0])
if name.startswith("position"):
    config = rj.FOREST_CONFIG.replace(alpha=0.9)
    fit = lambda: rj.fit_forest(data, config, 30, cuts="random", bootstrap=False,
                                self_loops="stay", **box)
else:
    fit = lambda: rj.fit_forest(data, None, 10, **box)
t = time.perf_counter(); fit(); cold = time.perf_counter() - t
t = time.perf_counter(); model = fit(); warm = time.perf_counter() - t
model.save(out)
sha = hashlib.sha256(np.asarray(model.values).tobytes()).hexdigest()[:12]
print(json.dumps({"cold_s": cold, "warm_s": warm, "leaves": int(model.n_leaves),
                  "values_sha": sha}))
"""


def _score(model_path: str) -> tuple[float, float]:
    """Closed-loop score and success of a saved visual forest on the maze (``rljc train``'s)."""
    import rljc_jax as rj
    from rljc_jax.envs import get_maze
    from rljc_jax.experiments import train as T
    from rljc_jax.experiments.config import TrainConfig

    cfg = TrainConfig()
    params = get_maze("paper")
    _, _, sense = T.build_sensor(cfg)
    (positions, is_exit, _, reference_map), _ = T.scoring_ground(cfg, params)
    s = T.score_model(cfg, params, sense, rj.load(model_path), positions, reference_map, is_exit)
    return s["normalized_score"], s["success_rate"]


def main(argv=None) -> None:
    from _report import machine_line, publish, run_child
    from bench_engine import baseline_worktree, build

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline-commit", default="c411361", help="the code to compare against")
    ap.add_argument("--rounds", type=int, default=1, help="alternations of the two versions")
    ap.add_argument("--datasets", nargs="+", default=["visual-10k", "position-10k"])
    ap.add_argument("--no-append", action="store_true", help="print only")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        base = baseline_worktree(args.baseline_commit, folder)
        try:
            rows = []
            for name in args.datasets:
                path = build(name, folder)
                runs = {"baseline": [], "checkout": []}
                for r in range(args.rounds):
                    for version, pp in (("baseline", str(base)), ("checkout", None)):
                        out = str(folder / f"{name}-{version}-{r}.npz")
                        # run from the temporary folder: from the checkout, its package would
                        # shadow the baseline's on the path
                        res = run_child(CHILD, [path, name, out], pp, folder, label=version)
                        if name.startswith("visual"):
                            res["score"], res["success"] = _score(out)
                        runs[version].append(res)
                        print(name, version, res, flush=True)
                rows.append((name, runs))
        finally:
            import subprocess

            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           check=False, capture_output=True)  # fmt: skip
    med = lambda runs, k: statistics.median(r[k] for r in runs)  # noqa: E731
    head = ("| dataset | version | warm fit (s) | cold fit (s) | leaves | score / success | "
            "warm ratio (baseline / checkout) |\n|---|---|---|---|---|---|---|")  # fmt: skip
    lines = []
    for name, runs in rows:
        ratio = med(runs["baseline"], "warm_s") / med(runs["checkout"], "warm_s")
        for version in ("baseline", "checkout"):
            rs = runs[version]
            sc = (f"{med(rs, 'score'):.3f} / {med(rs, 'success'):.3f}" if "score" in rs[0]
                  else "-")  # fmt: skip
            lines.append(
                f"| {name} | {version} | {med(rs, 'warm_s'):.1f} | {med(rs, 'cold_s'):.1f} | "
                f"{rs[0]['leaves']} | {sc} | {f'{ratio:.2f}x' if version == 'checkout' else ''} |"
            )
    setting = (
        f"`rj.fit_forest` against `{args.baseline_commit}`, fresh processes, versions "
        f"alternated, {args.rounds} round(s), medians. visual-10k: 10 trees, 40 FQI "
        "iterations (defaults); position-10k: 30 random-cut trees, all the data, alpha 0.9, "
        '`self_loops="stay"`.'
    )
    publish("bench_forest_speed", f"{machine_line()} {setting}\n\n{head}\n" + "\n".join(lines),
            not args.no_append)  # fmt: skip


if __name__ == "__main__":
    main()
