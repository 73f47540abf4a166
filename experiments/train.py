"""``rljc train``, runnable as a script: ``python experiments/train.py [options]``.

The logic lives in ``rljc_jax.experiments.train``; ``--help`` lists the options.
"""

import sys

from rljc_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
