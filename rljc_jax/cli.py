"""The ``rljc`` command: ``rljc COMMAND [options]``, one command per experiment.

- ``train``: the paper's visual navigation experiment (section 4), RLJC beside RLVC;
- ``data-scaling``: closed-loop quality against the number of interactions, visual percepts
  beside a position oracle;
- ``scaling-actions``: RLJC against neural fitted Q, a batch actor-critic and FQI + Extra-Trees
  as the action's dimensionality grows (``--family cube``, ``maze`` or ``chain``);
- ``compare``: every learner of the maze (paper RLJC, forest, refined forest, FQI+Extra-Trees,
  RLVC) on the same data and evaluation;
- ``refit-final``: a finished refined ``train`` run's last forest fitted again with more trees
  (its ``--final-trees`` twin, without collecting again).

Each command's options: ``rljc COMMAND --help``.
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
}


def _usage() -> str:
    first = __doc__.split("\n\n")[1]
    return f"usage: rljc {{{','.join(COMMANDS)}}} [options]\n\n{first}\n"


def main(argv=None) -> int:
    """Console entry point; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(), end="")
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"rljc: unknown command {command!r}; one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    status = importlib.import_module(COMMANDS[command]).main(rest)
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
