"""``rljc compare``, runnable as a script: ``python experiments/compare.py [options]``.

The logic lives in ``rljc_jax.experiments.compare``; ``--help`` lists the options.
"""

import sys

from rljc_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["compare", *sys.argv[1:]]))
