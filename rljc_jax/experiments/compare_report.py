"""``rljc compare --report``: one table and two plots from several measured runs.

The comparison grid (every learner, 10k and 40k interactions, both percept kinds, 3 data seeds) is
hours of fitting on a 2-core machine, so it is measured in pieces: ``rljc compare`` runs with
their own settings (a forest recipe, a sensor window) and ``rljc train`` runs. The report
reads their files (a compare ``results.json``: ``{"settings", "runs"}``; a train
``metrics.json``: its ``learners`` and ``config``) and labels each run with the settings it
differs in from the defaults *that matter to its learner* (the forest's settings for the
forests, the sensor's for visual percepts, ...), so one table row and one plot line is one
recipe: ``rljc-forest [growth=fixed-point, trees=30, min_leaf=5]``. A run measured twice (the
same label, percepts, budget and seed in two files) is kept once, from the first file given;
``FILE#learner,learner`` keeps only those learners' runs of a file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rljc_jax.experiments import learners, usage
from rljc_jax.experiments.config import RETIRED, TrainConfig
from rljc_jax.experiments.data_scaling import PERCEPTS

__all__ = ["LEARNERS", "EVALUATION_ROWS", "label_of", "load_runs", "plot", "report", "table"]

EVALUATION_ROWS = ("random", "reference")
"""The rows of the evaluation's own policies (the normalized score's 0 and 1): not learners,
so not in the registry; ``rljc compare`` scores them without fitting."""
LEARNERS = (*learners.names("compare"), *EVALUATION_ROWS)
"""The rows of ``rljc compare``, in the order of its tables."""

# settings every learner depends on (the task, the evaluation, the discount)
_SHARED = ("maze", "tapestry_seed", "gamma", "n_eval_starts", "horizon", "reference_grid",
           "value_grid")  # fmt: skip
_SENSOR = ("window", "epsilon")  # visual percepts only
RELEVANT = {**{name: learners.LEARNERS[name].settings for name in learners.names("compare")},
            **{name: () for name in EVALUATION_ROWS}}  # fmt: skip
"""The settings that matter to each row (a learner's are its registry entry's)."""
_SHORT = {"forest_growth": "growth", "forest_trees": "trees", "forest_iterations": "iterations",
          "forest_regrow_every": "regrow_every", "forest_cuts": "cuts", "forest_targets": "targets",
          "forest_self_loops": "self_loops",
          "forest_bootstrap": "bootstrap", "forest_alpha": "alpha", "forest_min_leaf": "min_leaf",
          "extra_trees_trees": "trees", "extra_trees_iterations": "iterations",
          "refine_rounds": "rounds"}  # fmt: skip
_METRICS = ("normalized_score", "success_rate", "mean_return", "value_correlation",
            "policy_agreement", "seconds", "leaves", "bytes")  # fmt: skip


def defaults() -> dict:
    """The settings of a default ``rljc compare`` run (``refine_rounds`` 3), with the retired
    settings at the values this version's runs match (an older file's runs at another value
    are labelled with it)."""
    d = TrainConfig().flat()
    return {**RETIRED, **d, "refine_rounds": 3}


def label_of(learner: str, percepts: str, settings: dict) -> str:
    """``learner`` and, in brackets, the settings that matter to it and differ from the
    defaults (a setting the file lacks counts as its default)."""
    if learner not in RELEVANT:
        raise ValueError(f"unknown learner {learner!r}; known {sorted(RELEVANT)}")

    def effective(d):  # the forest's leaf size: None is 2 re-grown, 5 fixed-point
        d = {**base, **d}
        if d.get("forest_min_leaf") is None:
            d["forest_min_leaf"] = 5 if d.get("forest_growth") == "fixed-point" else 2
        return d

    base = defaults()
    settings, base = effective(settings), effective({})
    keys = _SHARED + (_SENSOR if percepts == "visual" else ()) + RELEVANT[learner]
    if learner in EVALUATION_ROWS:  # the evaluation's policies: its settings only
        keys = ("maze", "n_eval_starts", "horizon", "reference_grid")
    if settings.get("forest_growth", base["forest_growth"]) == "fixed-point":
        regrown_only = ("forest_iterations", "forest_regrow_every", "forest_targets")
        keys = tuple(k for k in keys if k not in regrown_only)
    diff = [f"{_SHORT.get(k, k)}={settings[k]}" for k in keys
            if k in settings and settings[k] != base.get(k)]  # fmt: skip
    return f"{learner} [{', '.join(diff)}]" if diff else learner


def _read(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"--report: {path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"--report: {path} is not JSON ({e})") from None


def _split(spec) -> tuple[Path, set[str] | None]:
    """``FILE`` or ``FILE#learner,learner``: the file and the learners kept from it."""
    path, _, names = str(spec).partition("#")
    keep = {n for n in names.split(",") if n} if names else None
    unknown = sorted((keep or set()) - set(RELEVANT))
    if unknown:
        raise ValueError(f"--report: {spec}: unknown learners {unknown}; known {sorted(RELEVANT)}")
    return Path(path), keep


def load_runs(paths) -> tuple[list[dict], list[str]]:
    """The labelled runs of every file (``FILE#learner,...`` keeps those learners only), first
    file first; and a line per dropped duplicate."""
    rows, seen, dropped = [], set(), []
    for spec in paths:
        path, keep = _split(spec)
        d = _read(path)
        if isinstance(d, dict) and "runs" in d:  # rljc compare
            settings, runs = d.get("settings", {}), d["runs"]
        elif isinstance(d, dict) and "learners" in d and "config" in d:  # rljc train
            settings = {**d["config"], "refine_rounds": d["config"].get("rounds", 0)}
            runs = [{"learner": e["name"], "percepts": "visual", "n": e["interactions"],
                     "seed": d["config"]["seed"], **{k: e.get(k) for k in _METRICS}}
                    for e in d["learners"]]  # fmt: skip
        else:
            raise ValueError(f"--report: {path} is neither an rljc compare results.json nor "
                             f"an rljc train metrics.json")  # fmt: skip
        for r in runs:
            if keep is not None and r.get("learner") not in keep:
                continue
            try:
                label = label_of(r["learner"], r["percepts"], settings)
                key = (label, r["percepts"], int(r["n"]), int(r["seed"]))
            except (KeyError, TypeError) as e:
                raise ValueError(f"--report: {path} has a run without {e}") from None
            if key in seen:
                dropped.append(f"{path}: {key} is already in an earlier file")
                continue
            seen.add(key)
            rows.append({**r, "label": label, "source": Path(path).name})
    if not rows:
        raise ValueError("--report: the files hold no runs")
    return rows, dropped


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _label(row: dict) -> str:
    return row.get("label", row["learner"])


def _labels(rows: list[dict]) -> list[str]:
    """The labels of ``rows`` (a learner, or a learner and its recipe), in ``LEARNERS`` order."""
    first: dict[str, int] = {}
    for r in rows:
        first.setdefault(_label(r), LEARNERS.index(r["learner"]))
    return sorted(first, key=lambda lab: (first[lab], lab))


def table(rows: list[dict]) -> str:
    """A Markdown table: mean (and per-seed) score, success, value correlation, leaves."""
    order = {lab: i for i, lab in enumerate(_labels(rows))}
    keys = sorted({(r["percepts"], r["n"], _label(r)) for r in rows},
                  key=lambda k: (k[0], k[1], order[k[2]]))  # fmt: skip
    lines = ["| percepts | n | learner | score (mean; per seed) | success | value corr. | "
             "agreement | leaves | seconds |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for p, n, label in keys:
        rs = sorted((r for r in rows if (r["percepts"], r["n"], _label(r)) == (p, n, label)),
                    key=lambda r: r["seed"])  # fmt: skip

        def mean(k, rs=rs, digits=3):
            v = [r[k] for r in rs if r.get(k) is not None]
            return "" if not v else f"{np.mean(v):.{digits}f}"

        per_seed = " / ".join(_num(r["normalized_score"]) for r in rs)
        leaves = mean("leaves")
        lines.append(f"| {p} | {n} | {label} | {mean('normalized_score')} ({per_seed}) | "
                     f"{mean('success_rate')} | {mean('value_correlation')} | "
                     f"{mean('policy_agreement')} | {leaves.split('.')[0]} | "
                     f"{mean('seconds', digits=1)} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], folder: Path):
    """``score.png`` (score against interactions) and ``size.png`` (against leaves)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    kinds = [p for p in PERCEPTS if any(r["percepts"] == p for r in rows)]
    labels = _labels(rows)
    cmap = plt.get_cmap("tab10" if len(labels) <= 10 else "tab20")
    color = {lab: cmap(i % cmap.N) for i, lab in enumerate(labels)}  # one colour per recipe
    for name, xkey, xlabel in (("score.png", "n", "interactions"),
                               ("size.png", "leaves", "leaves of the model")):  # fmt: skip
        fig, axes = plt.subplots(1, max(1, len(kinds)), figsize=(6.4 * max(1, len(kinds)), 4.6),
                                 squeeze=False)  # fmt: skip
        for ax, p in zip(axes[0], kinds, strict=False):
            for label in labels:
                rs = [r for r in rows if r["percepts"] == p and _label(r) == label]
                rs = [r for r in rs if None not in (r.get(xkey), r["normalized_score"])]
                if not rs:
                    continue
                groups = sorted({r["n"] for r in rs})
                x = [np.mean([r[xkey] for r in rs if r["n"] == n]) for n in groups]
                y = [np.mean([r["normalized_score"] for r in rs if r["n"] == n]) for n in groups]
                ax.plot(x, y, "o-", label=label, color=color[label])
            ax.set_xscale("log")
            if xkey == "n":  # the budgets themselves as ticks
                sizes = sorted({r["n"] for r in rows if r["percepts"] == p})
                ax.set_xticks(sizes, [f"{n // 1000}k" if n % 1000 == 0 else str(n)
                                      for n in sizes])  # fmt: skip
                ax.minorticks_off()
            ax.set_xlabel(xlabel)
            ax.set_ylabel("normalized score (mean over seeds)")
            ax.set_title(f"{p} percepts")
            ax.set_ylim(-0.05, 1.05)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6, loc="lower right")
        fig.tight_layout()
        fig.savefig(folder / name, dpi=100)
        plt.close(fig)


REPORT_FILES = ("table.md", "score.png", "size.png")
"""The files a report writes."""


def report(paths, out, overwrite: bool = False) -> list[dict]:
    """``table.md``, ``score.png`` and ``size.png`` of the runs in ``paths``, in ``out``; a
    folder that holds them already is refused unless ``overwrite``."""
    rows, dropped = load_runs(paths)
    folder = usage.check_out(out)
    usage.check_fresh(folder, REPORT_FILES, overwrite, resumable=False)
    folder = usage.make_out(folder)
    for line in dropped:
        print(f"rljc compare --report: skipped {line}", flush=True)
    plot(rows, folder)
    (folder / "table.md").write_text(table(rows))
    return rows
