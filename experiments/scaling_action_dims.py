"""``rljc scaling-actions`` as a script: ``python experiments/scaling_action_dims.py [options]``.

The logic lives in ``rljc_jax.experiments.scaling_action_dims``; ``--help`` lists the options.
"""

import sys

from rljc_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["scaling-actions", *sys.argv[1:]]))
