"""Environments. ``maze``: the paper's visual navigation task (section 4), whose API is
re-exported here (``from rljc_jax.envs import collect_random, paper_maze, ...``)."""

from . import maze
from .maze import *  # noqa: F403

__all__ = list(maze.__all__)
