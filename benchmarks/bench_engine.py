"""Engine benchmark: this checkout's ``fit`` against a baseline commit's, same data, same run.

Datasets (built once by this checkout, saved to a temporary ``.npz``, fitted by both):

- ``synthetic-10k`` / ``synthetic-100k``: ``bench_core.synthetic`` (a = 1, min_leaf_size 5);
- ``visual-10k`` / ``visual-40k``: the maze's random interactions through the visual sensor
  (``rljc train``'s collection, window 192), min_leaf_size 10, headings in [0, 360);
- ``position-100k``: the same maze interactions with the true position as two real components.

Each (dataset, version) runs in a fresh subprocess (``PYTHONPATH`` set to the baseline's git
worktree for the baseline): one cold fit (compilation included, no persistent cache), then two
warm fits (the best is reported). Rows alternate baseline / checkout so that the shared
machine's load hits both alike; compare the ratios, not the seconds. The child also counts,
during one warm fit, the host <-> device transfers: device -> host reads (arrays materialized
on the host: ``int()``, ``float()``, ``np.asarray``, ``device_get``) and host -> device copies
(from JAX's transfer-guard log, plus explicit ``jax.device_put`` of host arrays), per outer
iteration.

``--rounds R`` runs the baseline and the checkout R times each, alternately (baseline, checkout,
baseline, ...), and reports each version's median seconds and the median of the R paired
ratios (each round's baseline over the checkout that ran right after it), with their range: on
a shared machine whose speed drifts by tens of percent within minutes, the paired ratios of
back-to-back processes hold where one round's do not.

``--million`` also fits 1M position interactions with this checkout (time, peak memory).
Prints the tables and appends them to BENCHMARKS.md. Usage:
    python benchmarks/bench_engine.py [--baseline-commit b2dbb35] [--datasets ...] [--rounds 3]
                                      [--million]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

DATASETS = ("synthetic-10k", "visual-10k", "visual-40k", "position-100k", "synthetic-100k")
SETTINGS = {  # name -> (min_leaf_size, action_high)
    "synthetic": (5, 1.0),
    "visual": (10, 360.0),
    "position": (10, 360.0),
}

CHILD = r"""
import json, os, resource, sys, time
print("rljc_jax from", __import__("rljc_jax").__file__, file=sys.stderr)
import numpy as np
import jax
import rljc_jax as rj
from jax._src import array as _array

path, min_leaf, high = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
z = np.load(path)
def percepts(prefix):
    bits = z[prefix + "bits"] if prefix + "bits" in z.files else None
    real = z[prefix + "real"] if prefix + "real" in z.files else None
    return rj.Percepts(bits=bits, real=real)
data = rj.Transitions(percepts("obs_"), z["action"], z["reward"], percepts("next_"), z["done"])
config = rj.RLJCConfig(gamma=0.9, min_leaf_size=min_leaf)
fit = lambda: rj.fit(data, config, action_low=[0.0], action_high=[high])
t = time.perf_counter(); model = fit(); cold = time.perf_counter() - t
if sys.argv[5] == "once":  # one fit: its time and memory
    print(json.dumps({
        "leaves": model.n_leaves, "iterations": len(model.history),
        "percept_tests": model.n_percept_tests, "action_tests": model.n_action_tests,
        "cold_s": cold, "warm_s": cold, "reads_per_iter": float("nan"),
        "uploads_per_iter": float("nan"),
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
    }))
    sys.exit(0)
warm = []
for _ in range(2):
    t = time.perf_counter(); again = fit(); warm.append(time.perf_counter() - t)
assert again.n_leaves == model.n_leaves
# transfers of one more warm fit: device -> host reads by any route (np.asarray is a
# zero-copy view on the CPU, a copy on an accelerator: it counts), host -> device from the log
reads, depth = [0], [0]
def counting(f, per_leaf=False):
    def g(*a, **k):
        if depth[0] == 0 and a:
            leaves = jax.tree_util.tree_leaves(a[0]) if per_leaf else [a[0]]
            reads[0] += sum(isinstance(x, jax.Array) for x in leaves)
        depth[0] += 1
        try:
            return f(*a, **k)
        finally:
            depth[0] -= 1
    return g
saved_np = np.asarray, np.array, jax.device_get
np.asarray, np.array = counting(np.asarray), counting(np.array)
jax.device_get = counting(jax.device_get, per_leaf=True)
# explicit uploads (jax.device_put of host arrays) are not in the transfer guard's log
puts, saved_put = [0], jax.device_put
def put(x, *a, **k):
    puts[0] += sum(isinstance(v, (np.ndarray, np.generic)) for v in jax.tree_util.tree_leaves(x))
    return saved_put(x, *a, **k)
jax.device_put = put
methods = ("__int__", "__float__", "__bool__", "__index__", "item", "tolist")
saved_m = {m: getattr(_array.ArrayImpl, m) for m in methods}
for m in methods:
    setattr(_array.ArrayImpl, m, counting(saved_m[m]))
log = os.open(sys.argv[4], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
saved = os.dup(2); os.dup2(log, 2)
with jax.transfer_guard_host_to_device("log"):
    counted_model = fit()
os.dup2(saved, 2); os.close(log)
np.asarray, np.array, jax.device_get = saved_np
jax.device_put = saved_put
for m in methods:
    setattr(_array.ArrayImpl, m, saved_m[m])
uploads = open(sys.argv[4]).read().count("host-to-device transfer") + puts[0]
iters = len(counted_model.history)
print(json.dumps({
    "leaves": model.n_leaves, "iterations": len(model.history),
    "percept_tests": model.n_percept_tests, "action_tests": model.n_action_tests,
    "cold_s": cold, "warm_s": min(warm),
    "reads_per_iter": reads[0] / iters, "uploads_per_iter": uploads / iters,
    "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
}))
"""


def _save(path: Path, data) -> None:
    arrays = {"action": data.action, "reward": data.reward, "done": data.done}
    for prefix, p in (("obs_", data.obs), ("next_", data.next_obs)):
        if p.bits is not None:
            arrays[prefix + "bits"] = np.asarray(p.bits)
        if p.real is not None:
            arrays[prefix + "real"] = np.asarray(p.real)
    np.savez(path, **{k: np.asarray(v) for k, v in arrays.items()})


def build(name: str, folder: Path) -> Path:
    """The dataset ``name`` as an ``.npz`` in ``folder`` (built by this checkout)."""
    import jax

    import rljc_jax as rj
    from rljc_jax.envs import collect_random, paper_maze

    kind, size = name.split("-")
    n = int(size[:-1]) * 1000
    path = folder / f"{name}.npz"
    if kind == "synthetic":
        from bench_core import synthetic

        _save(path, synthetic(n, 1))
        return path
    rt = collect_random(jax.random.PRNGKey(0), paper_maze(), n)
    if kind == "position":
        p, q = np.asarray(rt.pos), np.asarray(rt.next_pos)
        data = rj.Transitions(rj.Percepts(real=p), np.asarray(rt.action), np.asarray(rt.reward),
                              rj.Percepts(real=q), np.asarray(rt.done))  # fmt: skip
    else:
        from rljc_jax.experiments.config import TrainConfig
        from rljc_jax.experiments.train import build_sensor, sensed_transitions

        _, _, sense = build_sensor(TrainConfig())
        data = sensed_transitions(sense, rt.pos, rt.action, rt.reward, rt.next_pos, rt.done)
    _save(path, data)
    return path


def run_child(path: Path, name: str, pythonpath: str | None, folder: Path, once=False) -> dict:
    from _report import run_child as run

    min_leaf, high = SETTINGS[name.split("-")[0]]
    argv = [path, min_leaf, high, folder / "guard.log", "once" if once else "full"]
    return run(CHILD, argv, pythonpath, folder, label=f"{name}: child")


def baseline_worktree(commit: str, folder: Path) -> Path:
    where = folder / f"baseline-{commit}"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), commit],
                   check=True, capture_output=True)  # fmt: skip
    return where


def bandwidth_gbs() -> float:
    """Memory copy bandwidth of this machine (read + write bytes per second), best of 5."""
    a = np.ones(2**26, np.float32)  # 256 MiB
    b = np.empty_like(a)
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t)
    return 2 * a.nbytes / best / 1e9


def floor_bytes(path: Path) -> tuple[int, str]:
    """Bytes one outer iteration must touch at least, for the 10k dataset (see the note)."""
    z = np.load(path)
    n = z["reward"].shape[0]
    bits = z["obs_bits"]
    k = int((bits >= 0).sum(axis=1).max())
    entries = int((bits >= 0).sum())
    vocab = int(max(bits.max(), z["next_bits"].max())) + 1
    per_sample = 4 * (2 * k + 1 + 1 + 1) + 1 + 4 * 8  # bits, next bits, action, reward, leaf,
    # done, residual, rows of 8 compatible leaves
    accum = 256 * vocab * 8  # a pass of 256 aliased classes: counts and sums per word
    total = n * per_sample + 8 * entries + 2 * accum
    note = (f"n = {n}: the percept rows at their real width (k = {k}) for s and s', action, "
            f"reward, done, leaf, residual and 8 compatible leaves per sample; the {entries} "
            f"(sample, word) entries once; one 256-class (class, word) accumulator "
            f"({vocab} words, counts and sums) written and read")  # fmt: skip
    return total, note


def _compile(run: dict) -> float:
    return run["cold_s"] - run["warm_s"]


def _median(runs: list[dict]) -> dict:
    """The first run's counts with the median of the runs' seconds (and compile seconds)."""
    out = dict(runs[0])
    for key in ("cold_s", "warm_s"):
        out[key] = float(np.median([r[key] for r in runs]))
    out["compile_s"] = float(np.median([_compile(r) for r in runs]))
    return out


def _ratios(values: list[float]) -> str:
    """``2.61x`` for one round, ``2.61x [2.40-2.90]`` (median [range]) for several."""
    if len(values) == 1:
        return f"{values[0]:.2f}x"
    return f"{np.median(values):.2f}x [{min(values):.2f}-{max(values):.2f}]"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline-commit", default="b2dbb35", help="the code to compare against")
    ap.add_argument("--datasets", nargs="+", default=list(DATASETS), choices=DATASETS)
    ap.add_argument("--rounds", type=int, default=1, help="alternated runs of each version")
    ap.add_argument("--million", action="store_true", help="also fit 1M position interactions")
    ap.add_argument("--no-append", action="store_true")
    args = ap.parse_args(argv)
    import jax

    import rljc_jax

    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        base = baseline_worktree(args.baseline_commit, folder)
        try:
            for name in args.datasets:
                path = build(name, folder)
                olds, news = [], []
                for r in range(max(args.rounds, 1)):
                    olds.append(run_child(path, name, str(base), folder))
                    news.append(run_child(path, name, None, folder))
                    print(f"{name} round {r + 1}: warm {olds[-1]['warm_s']:.2f} / "
                          f"{news[-1]['warm_s']:.2f} s, compile {_compile(olds[-1]):.2f} / "
                          f"{_compile(news[-1]):.2f} s", flush=True)  # fmt: skip
                old, new = _median(olds), _median(news)
                old["rounds"] = new["rounds"] = list(zip(olds, news, strict=True))
                rows.append((name, old, new))
                brief = lambda r: {k: v for k, v in r.items() if k != "rounds"}  # noqa: E731
                print(name, "baseline", brief(old), "\n", name, "checkout", brief(new), flush=True)
                if name == "synthetic-10k":
                    b, note = floor_bytes(path)
                    gbs = bandwidth_gbs()
                    per_iter = new["warm_s"] / new["iterations"]
                    notes.append(
                        f"Physical floor of one outer iteration at synthetic-10k: about "
                        f"{b / 1e6:.1f} MB touched ({note}) at {gbs:.1f} GB/s (measured copy "
                        f"bandwidth) = {1e3 * b / gbs / 1e9:.2f} ms; measured "
                        f"{1e3 * per_iter:.1f} ms per iteration (warm, {new['iterations']} "
                        f"iterations), {per_iter / (b / gbs / 1e9):.0f}x the floor."
                    )
            if args.million:
                path = build("position-1000k", folder)
                big = run_child(path, "position-1000k", None, folder, once=True)
                rows.append(("position-1000k", None, big))
                print("position-1000k", big, flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           capture_output=True)  # fmt: skip

    head = ("| dataset | leaves (base / now) | iterations | warm s (base / now) | warm speed-up | "
            "cold s (base / now) | compile s (base / now, speed-up) | "
            "reads per iteration (base / now) | uploads per iteration (base / now) | "
            "peak RSS GB (now) |")  # fmt: skip
    lines = [head, "|" + "---|" * 10]
    for name, old, new in rows:
        if old is None:
            lines.append(
                f"| {name} (one cold fit) | {new['leaves']} | {new['iterations']} | - | - | "
                f"{new['cold_s']:.1f} | - | - | - | {new['peak_rss_gb']:.2f} |"
            )
            continue
        pairs = new["rounds"]
        warm_x = _ratios([o["warm_s"] / n["warm_s"] for o, n in pairs])
        compile_x = _ratios([_compile(o) / _compile(n) for o, n in pairs])
        lines.append(
            f"| {name} | {old['leaves']} / {new['leaves']} | {old['iterations']} / "
            f"{new['iterations']} | {old['warm_s']:.2f} / {new['warm_s']:.2f} | "
            f"{warm_x} | {old['cold_s']:.1f} / {new['cold_s']:.1f} | "
            f"{old['compile_s']:.1f} / {new['compile_s']:.1f} ({compile_x}) | "
            f"{old['reads_per_iter']:.1f} / {new['reads_per_iter']:.1f} | "
            f"{old['uploads_per_iter']:.1f} / {new['uploads_per_iter']:.1f} | "
            f"{new['peak_rss_gb']:.2f} |"
        )
    header = (
        f"\n## bench_engine ({datetime.date.today()})\n\nMachine: {platform.platform()}, "
        f"{os.cpu_count()} CPUs, backend {jax.default_backend()}; python "
        f"{sys.version.split()[0]}, jax {jax.__version__}, numpy {np.__version__}, "
        f"rljc_jax {rljc_jax.__version__}. Baseline: commit {args.baseline_commit} (a git "
        "worktree), run in the same session, each fit in a fresh process without the "
        "persistent compilation cache; warm = best of two fits after the cold one; compile = "
        f"cold - warm (compilation and tracing). Rounds: {max(args.rounds, 1)} (each version's "
        "median seconds; the speed-ups are the median of the paired rounds' ratios, their "
        "range in brackets). Reads: arrays materialized on the host; "
        "uploads: host-to-device copies (transfer-guard log and explicit device_put); both "
        "per outer iteration of a warm fit.\n\n"
    )
    text = header + "\n".join(lines) + "\n" + "".join(f"\n{n}\n" for n in notes)
    print(text)
    if not args.no_append:
        with open(ROOT / "BENCHMARKS.md", "a") as f:
            f.write(text)


if __name__ == "__main__":
    main()
