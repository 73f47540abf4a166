"""The experiments behind the ``rljc`` command (``rljc_jax.cli``): ``train`` (the paper's
section 4), ``data_scaling``, ``scaling_action_dims``; ``config`` and ``figures`` serve them.
``experiments/`` at the repository root holds thin runnable scripts over these modules."""
