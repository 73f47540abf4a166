"""``rljc refit-final``, runnable as a script:
``python experiments/refit_final.py RUN --final-trees N --out DIR``.

The logic lives in ``rljc_jax.experiments.refit_final``; ``--help`` lists the options.
"""

import sys

from rljc_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["refit-final", *sys.argv[1:]]))
