"""``rljc scaling-actions`` as a script: ``python experiments/scaling_actions.py [options]``.

The logic lives in ``rljc_jax.experiments.scaling_actions``; ``--help`` lists the options.
"""

import sys

from rljc_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["scaling-actions", *sys.argv[1:]]))
