"""Slow, obviously-correct NumPy oracles the tests compare the kernels to: ``reference`` (the
engine: leaf assignment, compatible sets, FQI, residuals, splits, the whole fit) and
``maze_reference`` (the maze's moves). Tests only (``reference`` needs scipy, from the ``test``
extra); the engine never imports them."""
