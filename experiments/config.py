"""Typed configuration of ``rljc train`` and the argparse CLI derived from it.

Every field of :class:`TrainConfig` becomes one ``--option`` (underscores as dashes) whose help
is the field's ``help`` metadata; booleans become ``--flag / --no-flag``.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from dataclasses import dataclass, field

from rljc_jax import RLJCConfig
from rljc_jax.envs import MAZES

__all__ = ["TrainConfig", "build_parser", "config_from_args", "NON_RESULT_FIELDS"]


def _opt(default, help: str):
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one run of the paper's visual navigation experiment (section 4)."""

    seed: int = _opt(0, "seed of the data collection, the fit and the evaluation starts")
    n_interactions: int = _opt(10000, "random interactions collected for each learner")
    maze: str = _opt("paper", f"maze layout, one of {sorted(MAZES)}")
    tapestry_seed: int = _opt(0, "seed of the procedural COIL-like tapestry")
    window: int = _opt(192, "side of the sensor's square window, in tapestry pixels")
    epsilon: float | None = _opt(None, "epsilon of the visual vocabulary (Eq. 11); default 200")
    gamma: float = _opt(0.9, "discount factor")
    tau: float = _opt(1e-6, "residual variance above which a class is aliased")
    alpha: float = _opt(0.05, "significance of the (Bonferroni-corrected) t-test of a split")
    bonferroni: bool = _opt(True, "Bonferroni-correct the t-test for the candidates of a class")
    min_leaf_size: int = _opt(10, "minimum interactions on each side of a split")
    max_iterations: int = _opt(200, "maximum outer iterations k")
    max_leaves: int = _opt(4096, "maximum joint classes")
    out: str = _opt("out/train", "output folder")
    resume: bool = _opt(False, "continue the interrupted run in the output folder")
    n_eval_starts: int = _opt(1000, "start positions of the closed-loop evaluation")
    horizon: int = _opt(100, "maximum moves per evaluation episode")
    reference_grid: int = _opt(100, "grid points per axis of the fine continuous reference")
    value_grid: int = _opt(50, "grid points per axis for value_correlation and values.png")
    rlvc: bool = _opt(True, "also fit RLVC on the 4-action version of the task")
    compile_cache: bool = _opt(
        True, "keep compiled XLA kernels in $RLJC_CACHE_DIR/xla (later runs skip compilation)"
    )

    def __post_init__(self):
        positive = ("n_interactions", "window", "max_leaves", "n_eval_starts", "horizon")
        for name in positive + ("min_leaf_size",):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("reference_grid", "value_grid"):  # interpolation / correlation need 2
            if getattr(self, name) < 2:
                raise ValueError(f"TrainConfig.{name} must be >= 2, got {getattr(self, name)}")
        if self.max_iterations < 0:
            raise ValueError(f"TrainConfig.max_iterations must be >= 0, got {self.max_iterations}")
        if self.maze not in MAZES:
            raise ValueError(f"TrainConfig.maze: unknown maze {self.maze!r}; known {sorted(MAZES)}")
        if self.epsilon is not None and self.epsilon <= 0:
            raise ValueError(f"TrainConfig.epsilon must be > 0, got {self.epsilon}")
        self.rljc_config()  # validates gamma, tau, alpha, ... with RLJCConfig's messages

    def rljc_config(self) -> RLJCConfig:
        """The engine's hyper-parameters for this run."""
        return RLJCConfig(
            gamma=self.gamma,
            tau=self.tau,
            alpha=self.alpha,
            min_leaf_size=self.min_leaf_size,
            bonferroni=self.bonferroni,
            max_iterations=self.max_iterations,
            max_leaves=self.max_leaves,
            seed=self.seed,
        )

    def result_fields(self) -> dict:
        """The fields that determine the results (a resumed run must match them)."""
        d = dataclasses.asdict(self)
        for name in NON_RESULT_FIELDS:
            d.pop(name)
        return d


NON_RESULT_FIELDS = (
    "out",
    "resume",
    "rlvc",
    "n_eval_starts",
    "horizon",
    "reference_grid",
    "value_grid",
    "compile_cache",
)
"""Fields that do not change the learnt RLJC model (a resumed run may change them)."""


def _base_type(tp):
    """``int`` for ``int``, ``float`` for ``float | None``, ..."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return args[0] if args else tp


def build_parser(prog: str = "rljc train") -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with one option per :class:`TrainConfig` field."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Reproduce the paper's visual navigation experiment (section 4): "
        "RLJC with continuous headings, RLVC with 4 discrete actions beside it.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    add_config_arguments(parser)
    return parser


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one option per :class:`TrainConfig` field to ``parser``."""
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        tp = _base_type(hints[f.name])
        flag = "--" + f.name.replace("_", "-")
        if tp is bool:
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default,
                help=f.metadata["help"],
            )  # fmt: skip
        else:
            parser.add_argument(flag, type=tp, default=f.default, help=f.metadata["help"])


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed arguments."""
    return TrainConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)})
