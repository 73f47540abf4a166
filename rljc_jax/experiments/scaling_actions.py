"""``rljc scaling-actions``: how RLJC scales with the dimensionality of the action (the paper's
open question), against the learners a user would pick instead, on the same data.

Families (``--family``):

- ``cube`` (family 1, ``scaling_cube``): a point in ``[0, 1]^d`` steered to a centred goal cube;
  every action component matters. Learners: RLJC (one tree), the RLJC forest, RLVC on the
  ``2^d`` corners, neural fitted Q (sampled max), NFQCA (actor-critic), FQI + Extra-Trees.
- ``maze`` (family 2, ``scaling_maze``): the paper's maze, the action ``(heading, length,
  ignored ...)``, visual percepts (or ``--percepts position``). Learners: RLJC, the forest (and
  the neural and Extra-Trees baselines on positions).
- ``chain``: the six-state chain of bit percepts, the smallest case
  (``scaling_action_dims``; its own options, ``rljc scaling-actions --family chain --help``).

For every seed, ``d`` and learner, one row is appended to ``OUT/results.json`` as it finishes
(``--resume`` skips the finished ones): normalized score, success, size (joint classes, or the
networks' parameters), action tests per component (joint trees), fit seconds, the cost of one
greedy action, bytes, and ``peak_rss_mb`` (the process's peak resident memory after the run: an
upper bound of the run's own). ``results.json`` also gets ``exponents``: per learner, the slope
of ``log(mean size)``, ``log(fit seconds)`` and ``log(greedy us)`` (the times the fastest
seed's: the first fit of each ``d`` compiles) against ``log d`` (least squares over the
dimensions run). ``scaling.png`` plots score, size, action tests and seconds against ``d``, one
line per learner. Every setting is checked before anything is written; a fresh sweep into a
folder that holds another is refused unless ``--overwrite``.

Usage::

    rljc scaling-actions --family cube --dims 1 2 3 4 6 8 --n 10000 --seeds 0 1 2
    rljc scaling-actions --family maze --dims 1 2 3 4 --n 10000 --learners rljc
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
from pathlib import Path
from typing import Any

import numpy as np

from rljc_jax.cache import release_compiled
from rljc_jax.experiments import scaling_cube, scaling_maze, usage
from rljc_jax.io import write_json

__all__ = ["FAMILIES", "SETTINGS", "run", "check_settings", "exponents", "plot", "main"]

PROG = "rljc scaling-actions"
DESCRIPTION = (
    "Measure how RLJC scales with the dimensionality of the action, beside neural fitted Q, a "
    "batch actor-critic, RLVC and FQI + Extra-Trees on the same data: on a hypercube where "
    "every action component matters (--family cube), on the paper's maze with more to "
    "control (--family maze) or on a six-state chain (--family chain). Each run is appended "
    "to OUT/results.json as it finishes, and OUT/scaling.png plots score, size, action tests "
    "and fit seconds against the dimension. The options shown are the family's: "
    "'rljc scaling-actions --family maze --help' lists the maze's."
)
FAMILIES = {"cube": scaling_cube, "maze": scaling_maze}
"""The grid families (``chain`` is ``scaling_action_dims``, dispatched by :func:`main`)."""
RUN_FILES = ("results.json", "scaling.png")
"""The files of a sweep in its output folder."""

SETTINGS: dict[str, tuple[Any, str]] = {
    "step": (usage.number(0.0, 1.0, low_open=True, high_open=False),
             "length of a move at full action, in (0, 1]"),
    "noise": (usage.number(0.0), "standard deviation of each move's Gaussian noise"),
    "percepts": (str, "what the learners see: 'visual' (the sensor's words) or 'position' "
                      "(the true (x, y); the neural and Extra-Trees learners need it)"),
    "forest_trees": (usage.integer(1), "trees of the RLJC forests"),
    "forest_iterations": (usage.integer(1), "FQI iterations of the re-grown RLJC forests"),
    "neural_iterations": (usage.integer(1), "fitted Q iterations of NFQ and NFQCA"),
    "nfq_samples": (usage.integer(1), "uniform action samples of NFQ's max"),
    "et_trees": (usage.integer(1), "trees of FQI + Extra-Trees"),
    "et_iterations": (usage.integer(1), "FQI iterations of FQI + Extra-Trees"),
    "n_eval_starts": (usage.integer(1), "start states of the closed-loop evaluation"),
    "horizon": (usage.integer(1), "maximum moves per evaluation episode"),
    "action_alpha": (usage.number(0.0, 1.0), "a stricter gate for the RLJC learners' action "
                                             "tests, in [0, 1) (0: none, one gate)"),
}  # fmt: skip
"""Every family setting: its argparse type (which checks it) and its help."""
_CHOICES = {"percepts": ("visual", "position")}


def check_settings(settings: dict) -> None:
    """Refuse (:class:`~rljc_jax.experiments.usage.UsageError`) a setting out of its range."""
    for key, value in settings.items():
        flag = "--" + key.replace("_", "-")
        if key in _CHOICES and value not in _CHOICES[key]:
            raise usage.UsageError(f"{flag} must be one of {_CHOICES[key]}, got {value!r}")
        if key in SETTINGS and key not in _CHOICES:
            try:
                SETTINGS[key][0](str(value))
            except argparse.ArgumentTypeError as e:
                raise usage.UsageError(f"{flag} {e}") from None


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def run(family: str, dims, n: int, seeds=(0,), learners=None, out=None, resume: bool = False,
        settings: dict | None = None, overwrite: bool = False) -> list[dict]:  # fmt: skip
    """Every (seed, d, learner) run of ``family``, appended to ``out/results.json``.

    Refuses (``usage.UsageError``, before writing anything) a bad family, learner, dimension,
    size, seed or setting, an ``out`` it cannot write, a fresh sweep into a folder that holds
    another (unless ``overwrite``) and a ``resume`` of a file made with other settings."""
    if family not in FAMILIES:
        raise usage.UsageError(f"--family: unknown family {family!r}; one of "
                               f"{sorted(FAMILIES)} (or chain)")  # fmt: skip
    module = FAMILIES[family]
    learners = list(module.LEARNERS if learners is None else learners)
    for learner in learners:
        if learner not in module.LEARNERS:
            raise usage.UsageError(f"--learners: unknown learner {learner!r} for {family}; "
                                   f"known {module.LEARNERS}")  # fmt: skip
    if not dims or min(dims) < 1:
        raise usage.UsageError(f"--dims must be >= 1, got {list(dims)}")
    if n < 1:
        raise usage.UsageError(f"--n must be >= 1, got {n}")
    if not all(0 <= s < usage.SEED_LIMIT for s in seeds):
        raise usage.UsageError(f"--seeds must lie in [0, 2**32), got {list(seeds)}")
    unknown = sorted(set(settings or {}) - set(module.DEFAULTS))
    if unknown:
        raise usage.UsageError(f"unknown settings of {family}: {unknown}")
    settings = {**module.DEFAULTS, **(settings or {})}
    check_settings(settings)
    settings = {**settings, "family": family, "n": int(n)}
    folder = usage.check_out(out or f"out/scaling_actions/{family}")
    path = folder / "results.json"
    rows = []
    if resume and path.exists():
        try:
            saved = json.loads(path.read_text())
            runs, old = saved["runs"], {**module.DEFAULTS, **saved.get("settings", {})}
        except (ValueError, KeyError, TypeError) as e:
            raise usage.UsageError(f"--resume: {path} is not a results file ({e})") from None
        # a key an older file lacks had its default
        if old != settings:
            diff = ", ".join(f"--{k.replace('_', '-')} {old.get(k)!r} / {v!r}"
                             for k, v in settings.items() if old.get(k) != v)  # fmt: skip
            raise usage.UsageError(f"--resume: {path} was made with other settings (file / "
                                   f"now): {diff}")  # fmt: skip
        rows = runs
    if not resume:
        usage.check_fresh(folder, RUN_FILES, overwrite, resumable=True)
    folder = usage.make_out(folder, RUN_FILES, overwrite)
    done = {(r["learner"], r["d"], r["seed"]) for r in rows}
    for seed in seeds:
        for d in dims:
            for learner in learners:
                if (learner, d, seed) in done:
                    continue
                row = module.run_learner(learner, int(d), int(n), int(seed), settings)
                row["peak_rss_mb"] = round(_peak_rss_mb(), 1)
                rows.append(row)
                write_json(path, {"settings": settings, "runs": rows,
                                  "exponents": exponents(rows)})  # fmt: skip
                print(f"{learner:>16} d {d} seed {seed}: score {row['normalized_score']:.3f} "
                      f"success {row['success_rate']:.3f} size {row['size']} "
                      f"fit {row['fit_seconds']:.1f} s greedy {row['greedy_us']:.1f} us",
                      flush=True)  # fmt: skip
                release_compiled(if_above=0.5)  # a long sweep must not run out of mappings
    for learner, slope in exponents(rows).items():
        greedy = f" greedy {slope['greedy_us']:.2f}" if "greedy_us" in slope else ""
        print(f"{learner:>16} growth exponents in d: size {slope['size']:.2f} "
              f"fit seconds {slope['fit_seconds']:.2f}{greedy}", flush=True)  # fmt: skip
    plot(rows, folder / "scaling.png")
    return rows


def _means(rows: list[dict], learner: str, key: str, stat=np.mean):
    rs = [r for r in rows if r["learner"] == learner and r.get(key) is not None]
    ds = sorted({r["d"] for r in rs})
    return ds, [float(stat([r[key] for r in rs if r["d"] == d])) for d in ds]


def exponents(rows: list[dict]) -> dict:
    """Per learner with two or more dimensions: the least-squares slope of ``log(mean size)``,
    of ``log(fit seconds)`` and of ``log(greedy us)`` (one greedy action) against ``log d``
    (1 = linear growth in ``d``). The times are the fastest seed's: the first fit of each
    ``d`` in a process pays the compilation, and the machine is shared."""
    out = {}
    for learner in dict.fromkeys(r["learner"] for r in rows):
        slopes = {}
        for key, stat in (("size", np.mean), ("fit_seconds", np.min), ("greedy_us", np.min)):
            ds, ys = _means(rows, learner, key, stat)
            ok = [(d, y) for d, y in zip(ds, ys, strict=True) if y > 0]
            if len(ok) < 2:
                continue
            x, y = np.log([d for d, _ in ok]), np.log([y for _, y in ok])
            slopes[key] = round(float(np.polyfit(x, y, 1)[0]), 3)
        if "size" in slopes and "fit_seconds" in slopes:
            out[learner] = slopes
    return out


def _total_action_tests(rows):
    for r in rows:
        per = r.get("action_tests_per_component")
        if per is not None:
            r = {**r, "action_tests": sum(per), "ignored_tests": sum(per[2:])}
        yield r


def plot(rows: list[dict], path: Path):
    """Score, size, action tests and fit seconds against ``d``, one line per learner (means
    over seeds); dashed: the action tests on the maze's ignored components."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = list(_total_action_tests(rows))
    fig, axes = plt.subplots(1, 4, figsize=(18, 3.8))
    panels = ("normalized_score", "size", "action_tests", "fit_seconds")
    for k, learner in enumerate(dict.fromkeys(r["learner"] for r in rows)):
        color = f"C{k}"  # one colour per learner in every panel
        for ax, key in zip(axes, panels, strict=True):
            ds, ys = _means(rows, learner, key)
            if ds and not (key == "action_tests" and not any(ys)):
                ax.plot(ds, ys, "o-", color=color, label=learner)
        mine = [r for r in rows if r["learner"] == learner]
        if any(r.get("ignored_fraction") is not None for r in mine):
            ds, ys = _means(mine, learner, "ignored_tests")
            axes[2].plot(ds, ys, "s--", color=color, label=f"{learner}: ignored")
    titles = ("normalized score", "model size (joint classes / parameters)",
              "action tests (joint trees)", "fit seconds")  # fmt: skip
    for ax, title in zip(axes, titles, strict=True):
        ax.set_xlabel("action components d")
        ax.set_title(title)
    axes[1].set_yscale("log")
    axes[2].set_yscale("symlog", linthresh=10)  # zero tests happen
    axes[3].set_yscale("log")
    for ax in (axes[0], axes[2]):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _family_parser() -> usage.Parser:
    p = usage.Parser(PROG, DESCRIPTION, add_help=False, allow_abbrev=False)
    p.add_argument("--family", choices=[*FAMILIES, "chain"], default="cube", metavar="FAMILY",
                   help="the task family: cube, maze or chain")  # fmt: skip
    return p


def _parser(family: str) -> usage.Parser:
    module = FAMILIES[family]
    p = usage.Parser(PROG, DESCRIPTION, usage="%(prog)s [--family FAMILY] [options]",
                     parents=[_family_parser()], allow_abbrev=False)  # fmt: skip
    p.add_argument("--dims", type=usage.integer(1), nargs="+", default=[1, 2, 3, 4, 6, 8],
                   metavar="D", help="action components of the tasks")  # fmt: skip
    p.add_argument("--n", type=usage.integer(1), default=10000,
                   help="random interactions per task")  # fmt: skip
    p.add_argument(
        "--seeds",
        type=usage.seed,
        nargs="+",
        default=[0, 1, 2],
        metavar="SEED",
        help="data seeds, one run of each dimension and learner per seed",
    )
    p.add_argument(
        "--learners",
        nargs="+",
        default=list(module.LEARNERS),
        choices=module.LEARNERS,
        metavar="LEARNER",
        help="learners to run (default: all of " + ", ".join(module.LEARNERS) + ")",
    )
    for k, v in module.DEFAULTS.items():
        kind, text = SETTINGS[k]
        p.add_argument("--" + k.replace("_", "-"), type=kind, default=v, help=text,
                       choices=_CHOICES.get(k))  # fmt: skip
    usage.add_out_arguments(p, f"out/scaling_actions/{family}", resume="skip the runs already "
                            "in OUT/results.json (made with the same settings)")  # fmt: skip
    return p


def main(argv=None) -> int:
    """``rljc scaling-actions [--family FAMILY] [options]``; returns the exit status (2: a
    refused command line, one line on stderr naming the flag)."""
    return usage.command(PROG, _main, argv)


def _main(argv) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    known, rest = _family_parser().parse_known_args(argv)
    if known.family == "chain":
        from rljc_jax.experiments import scaling_action_dims

        return scaling_action_dims.run_command(rest)
    args = _parser(known.family).parse_args(argv)
    usage.check_resume_overwrite(args)
    settings = {k: getattr(args, k) for k in FAMILIES[args.family].DEFAULTS}
    run(args.family, args.dims, args.n, args.seeds, args.learners, args.out, args.resume,
        settings, overwrite=args.overwrite)  # fmt: skip
    print(f"wrote {args.out}/results.json and {args.out}/scaling.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
