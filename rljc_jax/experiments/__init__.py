"""The experiments behind the ``rljc`` command (``rljc_jax.cli``): ``train`` (the paper's
section 4), ``data_scaling``, ``scaling_actions``, ``compare`` and ``refit_final``; ``config``,
``usage`` (the shared command line and its checks) and ``figures`` serve them.
``experiments/`` at the repository root holds thin runnable scripts over these modules."""
