"""The ``rljc`` command: ``rljc COMMAND [options]``, one command per experiment.

- ``train``: the paper's visual navigation experiment (section 4), RLJC beside RLVC;
- ``data-scaling``: closed-loop quality against the number of interactions, visual percepts
  beside a position oracle;
- ``scaling-actions``: RLJC against neural fitted Q, a batch actor-critic and FQI + Extra-Trees
  as the action's dimensionality grows (``--family cube``, ``maze`` or ``chain``);
- ``compare``: every learner of the maze (paper RLJC, forest, refined forest, FQI+Extra-Trees,
  RLVC) on the same data and evaluation;
- ``refit-final``: a finished refined ``train`` run's last forest fitted again with more trees
  (its ``--final-trees`` twin, without collecting again);
- ``gym``: every learner on a Gymnasium task (the ``gym`` extra), fitted on the same random
  interactions and scored in the real environment.

Each command's options: ``rljc COMMAND --help``; ``rljc --version`` prints the version. A
refused command line is one line on stderr naming the flag, and exit status 2.
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["main", "COMMANDS"]

COMMANDS = {
    "train": "rljc_jax.experiments.train",
    "data-scaling": "rljc_jax.experiments.data_scaling",
    "scaling-actions": "rljc_jax.experiments.scaling_actions",
    "compare": "rljc_jax.experiments.compare",
    "refit-final": "rljc_jax.experiments.refit_final",
    "gym": "rljc_jax.experiments.gym",
}


def _usage() -> str:
    first = __doc__.split("\n\n")[1].replace("``", "")
    return (f"usage: rljc COMMAND [options]   (rljc COMMAND --help; rljc --version)\n\n"
            f"{first}\n")  # fmt: skip


def _version() -> str:
    from rljc_jax import __version__

    return f"rljc {__version__}"


def main(argv=None) -> int:
    """Console entry point; returns the exit status (0, 2 for a refused command line, 130
    for an interrupted run)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(f"rljc: error: name a command, one of {', '.join(COMMANDS)} (rljc --help)",
              file=sys.stderr)  # fmt: skip
        return 2
    if argv[0] in ("-h", "--help"):
        print(_usage(), end="")
        return 0
    if argv[0] in ("-V", "--version"):
        print(_version())
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"rljc: error: unknown command {command!r}; one of {', '.join(COMMANDS)}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        status = importlib.import_module(COMMANDS[command]).main(rest)
    except SystemExit as e:  # --help
        return e.code if isinstance(e.code, int) else 0
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
