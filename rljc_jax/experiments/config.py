"""Typed configuration of ``rljc train`` and the argparse CLI derived from it.

:class:`TrainConfig` holds the run's settings and, in ``rljc``, the engine's
:class:`~rljc_jax.RLJCConfig`. Every field of both becomes one ``--option`` (underscores as
dashes; the engine's ``seed`` is the run's ``--seed``) whose help is the field's documentation;
booleans become ``--flag / --no-flag``. The dataclasses validate every value; the CLI reports a
refused one under its flag (``--n-interactions must be >= 1, got -5``, ``usage.flagged``).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from dataclasses import dataclass, field

from rljc_jax import RLJCConfig
from rljc_jax.envs import MAZES
from rljc_jax.envs.maze.evaluate import ReferenceSettings
from rljc_jax.experiments import usage
from rljc_jax.forest_fit import CHOICES

__all__ = [
    "FOREST_CHOICES",
    "RETIRED",
    "TrainConfig",
    "build_parser",
    "config_from_args",
    "retired_changes",
    "NON_RESULT_FIELDS",
]


def _opt(default, help: str):
    return field(default=default, metadata={"help": help})


FOREST_CHOICES = {
    "forest_cuts": CHOICES["cuts"],
    "forest_self_loops": CHOICES["self_loops"],
    "forest_growth": ("regrown", "fixed-point"),
}
"""The values of the forest's string options (the first is the default; ``rljc compare``
offers the same)."""

_FIXED_POINT_ONLY = {"forest_cuts": "take the best cuts only"}
"""The options the fixed-point trees take at their default only, and why."""

RETIRED = {"forest_targets": "joint"}
"""Settings that earlier versions wrote and this one no longer has, with the value that this
version's runs match (a run saved with another value cannot be resumed or refitted)."""


def retired_changes(saved: dict) -> dict:
    """The retired settings of ``saved`` (a run's flat settings) that differ from what this
    version does (:data:`RETIRED`)."""
    return {k: saved[k] for k, v in RETIRED.items() if k in saved and saved[k] != v}


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one run of the paper's visual navigation experiment (section 4)."""

    seed: int = _opt(0, "seed of the data collection, the fit and the evaluation starts")
    n_interactions: int = _opt(10000, "random interactions collected for each learner")
    maze: str = _opt("paper", f"maze layout, one of {sorted(MAZES)}")
    tapestry_seed: int = _opt(0, "seed of the procedural COIL-like tapestry")
    window: int = _opt(192, "side of the sensor's square window, in tapestry pixels")
    epsilon: float | None = _opt(None, "epsilon of the visual vocabulary (Eq. 11); default 200")
    out: str = _opt("out/train", "output folder")
    resume: bool = _opt(False, "continue the interrupted run in the output folder")
    overwrite: bool = _opt(False, "start a fresh run in an output folder that holds another "
                           "run, deleting its files first (without it such a run is "
                           "refused)")  # fmt: skip
    n_eval_starts: int = _opt(1000, "start positions of the closed-loop evaluation")
    horizon: int = _opt(100, "maximum moves per evaluation episode")
    reference_grid: int = _opt(100, "grid points per axis of the fine continuous reference")
    value_grid: int = _opt(50, "grid points per axis for value_correlation and values.png")
    rlvc: bool = _opt(True, "also fit RLVC on the 4-action version of the task")
    forest: bool = _opt(
        False,
        "also fit the forest of joint trees (rljc-forest, fit_forest; minutes at 10k visual "
        "interactions)",
    )
    forest_trees: int = _opt(10, "trees of the forest")
    forest_iterations: int = _opt(40, "FQI iterations of the forest")
    forest_regrow_every: int = _opt(4, "the forest's trees are re-grown every this many "
                                    "iterations")  # fmt: skip
    forest_cuts: str = _opt("best", "threshold candidates of the forest's trees: 'best' "
                            "(every partition) or 'random' (Extra-Trees' cuts)")  # fmt: skip
    forest_self_loops: str = _opt("bootstrap", "how the forest (either growth) values a move whose "
                                  "next percept is its percept (blocked): 'bootstrap' "
                                  "(r + gamma V(s)) or 'stay' (r / (1 - gamma), repeated "
                                  "forever)")  # fmt: skip
    forest_bootstrap: bool = _opt(True, "each forest tree learns from a bootstrap of the data "
                                  "(else from all of it)")  # fmt: skip
    forest_alpha: float = _opt(0.5, "t-test level of the forest trees' gate (no Bonferroni)")
    forest_min_leaf: int | None = _opt(None, "smallest class the forest trees' gate keeps "
                                       "(default 2 re-grown, 5 fixed-point)")  # fmt: skip
    forest_growth: str = _opt(
        "regrown",
        "how the forest's trees grow: 'regrown' (fit_forest: one FQI, every tree re-grown on "
        "its targets) or 'fixed-point' (fit_bagged: rj.fit trees on bootstraps, each to its "
        "own fixed point; the iterations and re-growth settings do not apply)",
    )
    forest_workers: int = _opt(
        2, "fixed-point trees fitted at once, in threads (the forest does not depend on it)"
    )
    rounds: int = _opt(0, "closed-loop refinement rounds of the forest (collect, add, refit)")
    round_size: int = _opt(5000, "interactions collected per refinement round")
    round_epsilon: float = _opt(0.2, "epsilon of the refinement rounds' epsilon-greedy policy")
    final_trees: int | None = _opt(None, "trees of the last round's forest, the one the run "
                                   "returns (default: --forest-trees; the earlier rounds "
                                   "collect with --forest-trees)")  # fmt: skip
    round_iterations: int | None = _opt(None, "FQI iterations of each refinement round's "
                                        "forest, started from the last round's forest's "
                                        "values (default: --forest-iterations, from the "
                                        "rewards)")  # fmt: skip
    extra_trees: bool = _opt(False, "also fit FQI+Extra-Trees (needs the baselines extra)")
    extra_trees_trees: int = _opt(50, "trees of FQI+Extra-Trees")
    extra_trees_iterations: int = _opt(50, "FQI iterations of FQI+Extra-Trees")
    compile_cache: bool = _opt(
        True, "keep compiled XLA kernels in $RLJC_CACHE_DIR/xla (later runs skip compilation)"
    )
    rljc: RLJCConfig = field(default_factory=RLJCConfig, metadata={"help": "engine settings"})
    """The engine's hyper-parameters (its ``seed`` is replaced by the run's ``seed``)."""

    def __post_init__(self):
        if not isinstance(self.rljc, RLJCConfig):
            raise TypeError(f"TrainConfig.rljc must be an RLJCConfig, got {type(self.rljc)}")
        for name in ("seed", "tapestry_seed"):
            if not 0 <= getattr(self, name) < usage.SEED_LIMIT:
                raise ValueError(f"TrainConfig.{name} must lie in [0, 2**32), got "
                                 f"{getattr(self, name)}")  # fmt: skip
        if self.rljc.seed != self.seed:  # one seed per run: the engine's follows the run's
            object.__setattr__(self, "rljc", self.rljc.replace(seed=self.seed))
        if self.resume and self.overwrite:
            raise ValueError("TrainConfig.resume continues the run in the output folder and "
                             "TrainConfig.overwrite replaces it: pass one of them")  # fmt: skip
        positive = ("n_interactions", "window", "n_eval_starts", "horizon", "forest_trees",
                    "forest_iterations", "forest_regrow_every", "forest_workers", "round_size",
                    "extra_trees_trees", "extra_trees_iterations")  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("reference_grid", "value_grid"):  # interpolation / correlation need 2
            if getattr(self, name) < 2:
                raise ValueError(f"TrainConfig.{name} must be >= 2, got {getattr(self, name)}")
        if self.maze not in MAZES:
            raise ValueError(f"TrainConfig.maze: unknown maze {self.maze!r}; known {sorted(MAZES)}")
        if self.rounds < 0:
            raise ValueError(f"TrainConfig.rounds must be >= 0, got {self.rounds}")
        if self.rounds and not self.forest:
            raise ValueError("TrainConfig.rounds refine the forest: they need --forest")
        if not 0.0 <= self.round_epsilon <= 1.0:
            raise ValueError(f"TrainConfig.round_epsilon must be in [0, 1], got "
                             f"{self.round_epsilon}")  # fmt: skip
        for name, values in FOREST_CHOICES.items():
            if getattr(self, name) not in values:
                raise ValueError(f"TrainConfig.{name} must be one of {values}, got "
                                 f"{getattr(self, name)!r}")  # fmt: skip
        if self.forest_growth == "fixed-point":  # rj.fit trees: the options' defaults only
            for name, why in _FIXED_POINT_ONLY.items():
                if getattr(self, name) != FOREST_CHOICES[name][0]:
                    raise ValueError(f"TrainConfig.{name}: the fixed-point trees (rj.fit) {why}")
        if self.final_trees is not None:
            if self.final_trees < 1:
                raise ValueError(f"TrainConfig.final_trees must be >= 1, got {self.final_trees}")
            if not self.rounds:
                raise ValueError("TrainConfig.final_trees sizes the last round's forest: it "
                                 "needs --rounds (else use --forest-trees)")  # fmt: skip
        if self.round_iterations is not None:
            if self.round_iterations < 1:
                raise ValueError(f"TrainConfig.round_iterations must be >= 1, got "
                                 f"{self.round_iterations}")  # fmt: skip
            if not self.rounds or self.forest_growth != "regrown":
                raise ValueError("TrainConfig.round_iterations sets the refinement rounds' "
                                 "re-grown forests: it needs --rounds and --forest-growth "
                                 "regrown")  # fmt: skip
        if self.forest_min_leaf is not None and self.forest_min_leaf < 1:
            raise ValueError(f"TrainConfig.forest_min_leaf must be >= 1, got "
                             f"{self.forest_min_leaf}")  # fmt: skip
        if not 0.0 < self.forest_alpha < 1.0:
            raise ValueError(f"TrainConfig.forest_alpha must lie in (0, 1), got "
                             f"{self.forest_alpha}")  # fmt: skip
        if self.epsilon is not None and not 0 < self.epsilon < float("inf"):
            raise ValueError(f"TrainConfig.epsilon must be a finite number > 0, got "
                             f"{self.epsilon}")  # fmt: skip

    @property
    def gamma(self) -> float:
        return self.rljc.gamma

    @property
    def reference(self) -> ReferenceSettings:
        """The fine reference of every score of the run (one value: the evaluation's cached
        baselines are found again by it)."""
        return ReferenceSettings(grid=self.reference_grid)

    def rljc_config(self) -> RLJCConfig:
        """The engine's hyper-parameters for this run."""
        return self.rljc

    def replace(self, **changes) -> TrainConfig:
        """A copy with ``changes``; engine fields (``gamma=...``) go to ``rljc``."""
        engine = {k: changes.pop(k) for k in list(changes) if k in ENGINE_FIELDS}
        if engine:
            changes["rljc"] = changes.get("rljc", self.rljc).replace(**engine)
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_flat(cls, flat: dict) -> TrainConfig:
        """The settings of a :meth:`flat` dict (``metrics.json``'s ``config``); a key it lacks
        (an older file) keeps its default. A retired setting at another value than this
        version's (:data:`RETIRED`) is refused."""
        retired = retired_changes(flat)
        if retired:
            raise ValueError(f"the run used settings this version no longer has: {retired}")
        names = {f.name for f in dataclasses.fields(cls)} - {"rljc"}
        run = {k: v for k, v in flat.items() if k in names}
        engine = {k: v for k, v in flat.items() if k in ENGINE_FIELDS}
        return cls(**run, rljc=RLJCConfig(**engine, seed=run.get("seed", cls.seed)))

    def result_fields(self) -> dict:
        """The fields that determine the results (a resumed run must match them), flat: the
        engine's fields beside the run's, as older checkpoints wrote them."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "rljc"}
        d.update({k: v for k, v in dataclasses.asdict(self.rljc).items() if k != "seed"})
        for name in NON_RESULT_FIELDS:
            d.pop(name)
        return d

    def flat(self) -> dict:
        """Every setting as one flat dict (``metrics.json``)."""
        return {**self.result_fields(), **{k: getattr(self, k) for k in NON_RESULT_FIELDS}}


NON_RESULT_FIELDS = (
    "out",
    "resume",
    "overwrite",
    "rlvc",
    "forest",
    "rounds",
    "extra_trees",
    "extra_trees_trees",
    "extra_trees_iterations",
    "n_eval_starts",
    "horizon",
    "reference_grid",
    "value_grid",
    "compile_cache",
    "forest_workers",
)
"""Fields that do not change the learnt RLJC model (a resumed run may change them)."""

ENGINE_FIELDS = tuple(f.name for f in dataclasses.fields(RLJCConfig) if f.name != "seed")
"""The engine's fields, as options of the CLI."""


def _field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (its attribute docstrings)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]  # the class definition
    docs = {}
    for a, b in zip(body, body[1:], strict=False):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr):
            if isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
                assert isinstance(a.target, ast.Name)
                docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def _base_type(tp):
    """``int`` for ``int``, ``float`` for ``float | None``, ..."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return args[0] if args else tp


def build_parser(prog: str = "rljc train") -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with one option per :class:`TrainConfig` field."""
    parser = usage.Parser(
        prog,
        "Reproduce the paper's visual navigation experiment (section 4): RLJC learns joint "
        "classes of percepts and continuous headings, RLVC learns from 4 discrete actions "
        "beside it, and both are scored in closed loop against a fine reference. Outputs and "
        "checkpoints go to --out; --resume continues an interrupted run.",
    )
    add_config_arguments(parser)
    return parser


def _add(parser, flag, tp, default, help):
    if tp is bool:
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                            help=help)  # fmt: skip
    else:
        parser.add_argument(flag, type=tp, default=default, help=help)


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one option per :class:`TrainConfig` and engine (:class:`RLJCConfig`) field."""
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        if f.name == "rljc":
            continue
        flag = "--" + f.name.replace("_", "-")
        _add(parser, flag, _base_type(hints[f.name]), f.default, f.metadata["help"])
    engine = parser.add_argument_group("engine (RLJCConfig)")
    hints, docs, default = typing.get_type_hints(RLJCConfig), _field_docs(RLJCConfig), RLJCConfig()
    for name in ENGINE_FIELDS:
        flag = "--" + name.replace("_", "-")
        _add(engine, flag, _base_type(hints[name]), getattr(default, name), docs.get(name, ""))


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed arguments."""
    engine = RLJCConfig(seed=args.seed, **{k: getattr(args, k) for k in ENGINE_FIELDS})
    run = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
           if f.name != "rljc"}  # fmt: skip
    return TrainConfig(rljc=engine, **run)
