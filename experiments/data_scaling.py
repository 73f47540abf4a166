"""``rljc data-scaling``, runnable as a script: ``python experiments/data_scaling.py [options]``.

The logic lives in ``rljc_jax.experiments.data_scaling``; ``--help`` lists the options.
"""

import sys

from rljc_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["data-scaling", *sys.argv[1:]]))
